import sys

from .cli import main

if __name__ == "__main__":  # a spawned tracker process imports this module again
    sys.exit(main())
