"""Hypothesis profiles for the fuzz tests (tests/test_fuzz_decoders.py).

* ``ci`` (the default): a few hundred examples per target, no deadline; the fuzz file runs in well
  under a minute on two cores.
* ``fuzz``: 100 000 examples per target (``FUZZ_EXAMPLES`` changes that), for a long run now and then::

      HYPOTHESIS_PROFILE=fuzz nice -n 19 .venv/bin/python -m pytest -q tests/test_fuzz_decoders.py \\
          -p no:cacheprovider --hypothesis-show-statistics

The fuzz tests apply the profile named by ``HYPOTHESIS_PROFILE`` themselves (``settings.get_profile``)
instead of it being loaded for the whole session: some tests (test_orientation.py) use ``@given``
without ``@settings``, and a session-wide profile would change how many examples they run.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", max_examples=300, deadline=None)
settings.register_profile("fuzz", max_examples=int(os.environ.get("FUZZ_EXAMPLES", "100000")), deadline=None)
