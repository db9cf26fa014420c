"""skyfleet.trust must not pull in torch, PettingZoo, gymnasium or rerun."""

import subprocess
import sys


def test_trust_imports_no_heavy_frameworks():
    code = (
        "import sys\n"
        "import skyfleet.trust.chain, skyfleet.trust.sync, skyfleet.commands.ledger\n"
        "bad = [m for m in ('torch', 'pettingzoo', 'gymnasium', 'rerun') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
