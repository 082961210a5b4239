"""``python -m polarstream``."""
import sys

from polarstream.cli import main

sys.exit(main())
