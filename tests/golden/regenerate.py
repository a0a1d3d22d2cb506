"""Rewrite the expected outputs of the golden tests: ``python tests/golden/regenerate.py``.

Run only after checking that a change of the reader output is intended.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from golden_common import GOLDEN, LOGS, summarize  # noqa: E402


def main() -> None:
    for name in LOGS:
        out = GOLDEN / (name.split(".")[0] + ".json")
        out.write_text(json.dumps(summarize(name), indent=1, sort_keys=True) + "\n")
        print("wrote", out)


if __name__ == "__main__":
    main()
