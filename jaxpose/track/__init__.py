"""The tracking loop: frame after frame, chunked and resumable, into ``runs/NAME/``."""
