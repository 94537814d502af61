import sys

from torchplan.cli import main

sys.exit(main())
