from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1] / "service"))

# ``station`` is the root conftest's (the default station)
from service_fixtures import pki, tagmap  # noqa: E402, F401
