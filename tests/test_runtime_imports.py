"""Training, evaluation and the service run without torch (a dev dependency only)."""

from __future__ import annotations

import subprocess
import sys


def test_nothing_at_run_time_imports_torch() -> None:
    code = (
        "import sys\n"
        "import wetwell.cli, wetwell.stages, wetwell.control.ppo.train, wetwell.control.ppo.policy\n"
        "import wetwell.evaluate.evaluate, wetwell.service.runner, wetwell.emulator.env\n"
        "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
