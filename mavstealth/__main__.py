import sys

from mavstealth.cli.main import main

sys.exit(main())
