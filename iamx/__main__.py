"""`python -m iamx` is the `iamx` command."""

import sys

from iamx.cli import main

sys.exit(main())
