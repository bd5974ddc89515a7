"""`python -m granconv` is the `granconv` command."""
import sys

from granconv.cli import main

sys.exit(main())
