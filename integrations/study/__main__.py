"""``python -m integrations.study``: the study command (:func:`integrations.study.cli.main`)."""

import sys

from integrations.study.cli import main

if __name__ == "__main__":
    sys.exit(main())
