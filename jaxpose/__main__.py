"""``python -m jaxpose``: the same command line as ``jaxpose``."""

from jaxpose.cli import main

if __name__ == "__main__":
    main()
