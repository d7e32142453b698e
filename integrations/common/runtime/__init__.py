"""The runtime the reference agents' training loops share, one module per job:

* :mod:`~integrations.common.runtime.configs`: the shared flags (:class:`RunConfig`,
  :class:`OnlineConfig`, the presets' names);
* :mod:`~integrations.common.runtime.threads`: the device and the torch CPU threads
  (``--device``, ``--threads auto``);
* :mod:`~integrations.common.runtime.startup`: what a run does before its first step (seeds,
  ``--gym-packages``, the ``--capture-video`` check, the environments);
* :mod:`~integrations.common.runtime.evaluation`: deterministic evaluation episodes, of one
  agent or of a population's members together, and their reset seeds;
* :mod:`~integrations.common.runtime.resume`: the checks before a checkpoint is resumed, and
  a population's interrupted checkpoint commit recovered;
* :mod:`~integrations.common.runtime.signals`: SIGINT / SIGTERM / SIGHUP turned into a
  checkpoint and a clean stop;
* :mod:`~integrations.common.runtime.run`: one run's side of the online loop
  (:class:`~integrations.common.runtime.run.TrainingRun`);
* :mod:`~integrations.common.runtime.training`: the online loop itself
  (:func:`~integrations.common.runtime.training.run_off_policy`,
  :func:`~integrations.common.runtime.training.train_runs`);
* :mod:`~integrations.common.runtime.console`: the progress bar, the notes, the end-of-run
  lines and the figures hook.

The offline loop (:mod:`integrations.common.offline_loop`) is built from the same pieces.
:mod:`integrations.common.loop` re-exports the public names of all of them under their old
address. The runtime never imports :mod:`integrations.analysis`: the end-of-run figures come
through a hook (:class:`~integrations.common.runtime.console.Figures`) that the agents'
entry points fill with :func:`integrations.analysis.plots.plot_run`.
"""
