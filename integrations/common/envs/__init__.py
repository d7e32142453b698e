"""Environment factory for the paper's benchmark suites.

One call, :func:`make_env`, builds any environment of the suites that the ACE paper
evaluates on (paper, Appendix "Environment setup": MuJoCo, Meta-World, DeepMind Control,
Adroit, Shadow Dexterous Hand, panda-gym, plus sparse-reward variants), behind one contract:

* a :class:`gymnasium.Env` whose observation is a flat ``float32`` vector in a
  :class:`~gymnasium.spaces.Box` and whose action space is a ``Box`` exposed as the suite
  defines it (rescaling to ``[-1, 1]`` is the agent's business; pass
  ``normalize_actions=True`` to get gymnasium's ``RescaleAction`` instead);
* ``terminated`` and ``truncated`` kept apart: a time-limit end is reported as
  ``truncated``, never as ``terminated``;
* seeded by ``seed``: the first ``reset()`` (with or without a seed of its own) after
  ``make_env(name, seed)`` gives the same observation for the same seed, and the action
  space is seeded too, so random warm-up actions are reproducible;
* manipulation suites report ``info["success"]`` (a ``bool``) at every step, whatever the
  suite's own key (``success`` or ``is_success``); :func:`success_from_info` reads it;
* ``sparse=True`` replaces the reward by ``1.0`` on task success and ``0.0`` otherwise.
  The authors' released code leaves the reward dense when asked for a sparse task; here it
  really is sparse. Asking for it on an environment without a success signal (MuJoCo
  locomotion, DeepMind Control) is an error, unless ``success_threshold`` defines success.

The modules:

* :mod:`~integrations.common.envs.registry`: the suites (:data:`SUITES`,
  :func:`list_suites`, :func:`env_suite`), the single place that knows each suite's names,
  shapes, success signal, versions and builder; :func:`suite_table_markdown` is the
  README's table of suites.
* :mod:`~integrations.common.envs.factory`: :func:`make_env`.
* :mod:`~integrations.common.envs.wrappers`: the generic wrappers of the contract.
* :mod:`~integrations.common.envs.dmc`: :class:`DMCEnv`, the DeepMind Control adapter.
* :mod:`~integrations.common.envs.panda`: the panda-gym builder (pybullet, headless).
* :mod:`~integrations.common.envs.builders`: the Meta-World and gymnasium / robotics
  builders with their version diagnostics (and each suite's notes).
* :mod:`~integrations.common.envs.spec`: what one suite is (:class:`Suite`) and the errors.
* :mod:`~integrations.common.envs.packages`: :func:`import_gym_packages`, the packages
  that register a user's own gymnasium ids (``--gym-packages``).

>>> env = make_env("Pendulum-v1", seed=0)
>>> env.observation_space.shape, env.observation_space.dtype, env_suite("Pendulum-v1")
((3,), dtype('float32'), 'gymnasium')
"""

from integrations.common.envs.builders import (
    METAWORLD_MAX_STEPS,
    METAWORLD_PREFIX,
    METAWORLD_VARIED_PREFIX,
    ensure_registered,
)
from integrations.common.envs.dmc import DMC_PREFIX, DMCEnv
from integrations.common.envs.factory import make_env
from integrations.common.envs.packages import GymPackageError, check_package_names, import_gym_packages
from integrations.common.envs.panda import PANDA_PREFIX
from integrations.common.envs.registry import (
    SPARSE_UNSUPPORTED_SUITES,
    SUITES,
    SUPPORTED_PREFIXES,
    env_suite,
    list_suites,
    suite_table_markdown,
)
from integrations.common.envs.spec import (
    BuildOptions,
    Suite,
    SuiteUnavailableError,
    UnknownEnvironmentError,
)
from integrations.common.envs.wrappers import (
    DictObservationPart,
    Float32Observation,
    SeededFirstReset,
    SparseReward,
    SuccessInfo,
    success_from_info,
)

#: The former name of :class:`Suite` (kept for code that imports it).
SuiteInfo = Suite

__all__ = [
    "DMC_PREFIX",
    "METAWORLD_MAX_STEPS",
    "METAWORLD_PREFIX",
    "METAWORLD_VARIED_PREFIX",
    "PANDA_PREFIX",
    "SPARSE_UNSUPPORTED_SUITES",
    "SUITES",
    "SUPPORTED_PREFIXES",
    "BuildOptions",
    "DMCEnv",
    "DictObservationPart",
    "Float32Observation",
    "GymPackageError",
    "SeededFirstReset",
    "SparseReward",
    "SuccessInfo",
    "Suite",
    "SuiteInfo",
    "SuiteUnavailableError",
    "UnknownEnvironmentError",
    "check_package_names",
    "ensure_registered",
    "env_suite",
    "import_gym_packages",
    "list_suites",
    "make_env",
    "success_from_info",
    "suite_table_markdown",
]
