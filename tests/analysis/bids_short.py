"""Short one-subject dry runs of every example session, for the BIDS export tests."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from handlab.protocols import LIBRARY_DIR
from handlab.sessions import EXAMPLES_DIR

#: Protocol text edits that shorten a study beyond one repetition per block.
SHORTEN = {
    "force-level-tracking": (("level_duration_s = 100", "level_duration_s = 8"),
                             ("rest_after_s = 600", "rest_after_s = 2")),
    "gesture-elm": (("repetitions = 50", "repetitions = 2"),),
}


def examples() -> list[str]:
    return sorted(p.stem for p in EXAMPLES_DIR.glob("*.toml"))


def write_short(folder: Path, example: str, facts: str = "") -> Path:
    """A one-subject session of ``example`` with every block run once, in ``folder``."""
    src = (EXAMPLES_DIR / f"{example}.toml").read_text()
    data = tomllib.loads(src)
    proto_ref = data["session"]["protocol"]
    name = proto_ref.split(":", 1)[1] if proto_ref.startswith("library:") else Path(proto_ref).stem
    text = (LIBRARY_DIR / f"{name}.toml").read_text()
    for old, new in SHORTEN.get(name, ()):
        text = text.replace(old, new)
    folder.mkdir(parents=True, exist_ok=True)
    proto = folder / f"{name}.toml"
    proto.write_text(text)
    blocks = [b["id"] for b in tomllib.loads(text)["blocks"]]
    subject = data["subjects"]["ids"][0]
    devices = re.search(r"^\[devices\]\n(.*?)(?=^\[|\Z)", src, re.S | re.M).group(1)
    reps = ", ".join(f'"{b}" = 1' for b in blocks)
    path = folder / f"{example}.toml"
    path.write_text(f'[session]\nid = "{example}-short"\nstudy = "{data["session"]["study"]}"\n'
                    f'protocol = "{proto}"\nseed = 7\n\n[subjects]\nids = ["{subject}"]\n'
                    f'simulated = true\n{facts}\n[devices]\n{devices}\n'
                    f'[schedule]\nrepetitions = {{ {reps} }}\nnote = "one of each block"\n')
    return path
