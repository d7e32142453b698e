"""Kept for old command lines: the study command is :mod:`integrations.study` now.

``python benchmarks/study.py ...`` runs ``python -m integrations.study ...`` with the same
options (local or Ray backend, spec files, search, report); see its ``--help``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from integrations.study import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
