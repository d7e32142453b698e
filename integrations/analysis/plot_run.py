"""Redraw a run directory's figures from its CSVs (:func:`integrations.analysis.plots.plot_run`)::

    python -m integrations.analysis.plot_run RUN_DIR [--out DIR] [--title TITLE]
"""

from integrations.analysis.plots import main

if __name__ == "__main__":
    main()
