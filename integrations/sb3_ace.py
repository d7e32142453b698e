"""The stable-baselines3 drop-in, under its former name: it moved to :mod:`ace_plug.sb3`
(``pip install 'ace-plug[sb3]'``), which an SB3 user imports from the package they installed.

Every name of :mod:`ace_plug.sb3` is importable from here as before
(``from integrations.sb3_ace import ACESAC``), as the same object; so are the classes
:func:`ace_plug.sb3.ace` makes, so that checkpoints saved when the classes lived here (SB3's
cloudpickle names a policy class ``integrations.sb3_ace.ACEMlpPolicy``) still load. New code:
``from ace_plug.sb3 import ACESAC``.
"""

from __future__ import annotations

from typing import Any

import ace_plug.sb3 as _sb3
from ace_plug.sb3 import *  # noqa: F403
from ace_plug.sb3 import __all__ as __all__


def __getattr__(name: str) -> Any:
    """Any other name of :mod:`ace_plug.sb3` (the classes ``ace()`` made, ``ace_settings``, ...)."""
    return getattr(_sb3, name)
