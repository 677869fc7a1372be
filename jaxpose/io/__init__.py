"""Reading and writing the session folder (see the data-set layout in the README)."""
