"""Suite-wide test settings.

Hypothesis draws its examples from a fixed seed (``derandomize``) unless
``HYPOTHESIS_PROFILE=explore`` is set: a property test then fails or passes the same way on
every run of the same code, so CI cannot turn red at random on a case a run happened to
draw (as happened once); exploring for new cases is a deliberate run.
Failures print the reproduction blob either way.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("repro", derandomize=True, print_blob=True)
settings.register_profile("explore", print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repro"))
