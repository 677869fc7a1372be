"""The run record: typed values for what a tracking run writes, each file with one writer and
one reader (poses: :mod:`jaxpose.record.poses`)."""
