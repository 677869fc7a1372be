"""The first-frame annotation web page (`jaxpose annotate`)."""
