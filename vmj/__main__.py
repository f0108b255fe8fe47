import sys

from vmj.cli import main

sys.exit(main())
