"""Redraw a run directory's figures from its CSVs (:func:`integrations.common.plots.plot_run`)::

    python -m integrations.common.plot_run RUN_DIR [--out DIR] [--title TITLE]
"""

from integrations.common.plots import main

if __name__ == "__main__":
    main()
