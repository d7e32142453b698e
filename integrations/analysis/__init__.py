"""The analysis side of the reference agents: what is read, computed and drawn from run logs.

One job per module:

* :mod:`~integrations.analysis.logs`: the run folders of a study and their CSVs
  (:func:`~integrations.analysis.logs.find_runs`, uniform causal fits);
* :mod:`~integrations.analysis.stats`: rliable's statistics (IQM, optimality gap,
  probability of improvement) with seeded stratified bootstrap intervals;
* :mod:`~integrations.analysis.scores`: each task's score (success rate, normalised or raw
  return), final and AUC;
* :mod:`~integrations.analysis.report`: the study report (``<name>.md`` / ``.csv``), written
  by :mod:`~integrations.analysis.markdown` and drawn by
  :mod:`~integrations.analysis.report_plots`; ``python -m integrations.analysis.report``;
* :mod:`~integrations.analysis.plots`: a run's end-of-run figures (learning curve, causal
  weights, dormancy); ``python -m integrations.analysis.plot_run``;
* :mod:`~integrations.analysis.power`: how many seeds an effect needs (t tests, and exact
  tests of proportions for success rates);
* :mod:`~integrations.analysis.comparison`: one comparison of two arms, unpaired and paired by
  seed (what the seeds saw and could detect);
* :mod:`~integrations.analysis.schedule`: the resets and causal fits a run took, from its logs;
* :mod:`~integrations.analysis.mechanism`: the mechanism figures (dormancy and causal
  weights over training, per task).

Nothing is imported here: ``import integrations.analysis.plots`` (every agent run's closing
plots) does not import the study's statistics.
"""
