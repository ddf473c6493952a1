"""``python -m nullstress.campaign exec OP JOB_ID``: the flow entry point of a campaign's job scripts."""
from __future__ import annotations

import os
import sys

from ..errors import NullstressError
from .project import open_campaign


def main():
    """``python -m nullstress.campaign exec OP JOB_ID`` (and flow's other sub-commands) in a campaign."""
    try:
        _, project = open_campaign(os.getcwd())
    except NullstressError as exc:
        print(f"nullstress.campaign: error: {exc}", file=sys.stderr)
        raise SystemExit(2)
    project.main()


if __name__ == "__main__":
    main()
