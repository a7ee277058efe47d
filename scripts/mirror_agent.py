"""A trained agent turned mirror-symmetric without training: a copy of its run or agent
folder (config and checkpoints; not its evaluations) whose config.json sets
`mirror_symmetric`, so every command that loads it (`eval scenario`, `sweep-push`,
scripts/gait_bias.py, ...) runs the policy averaged with its own mirror image
(hrp4_mjx/rl/mirror.py). The parameters are the source's, bit for bit; config.json
records the source under `mirrored_from`.

Usage: python scripts/mirror_agent.py SOURCE_FOLDER OUT_FOLDER
"""

from __future__ import annotations

import json
import os
import shutil
import sys


def copy_agent(source: str, out: str, edit, source_key: str) -> str:
    """Write OUT as SOURCE's checkpoints/ and its config.json changed by edit(saved) (which
    raises SystemExit where the change does not apply); the source is recorded under
    source_key. Returns out."""
    config_path = os.path.join(source, "config.json")
    if not os.path.isfile(config_path) or not os.path.isdir(os.path.join(source, "checkpoints")):
        raise SystemExit(f"{source!r} is not a run or agent folder (needs config.json and checkpoints/)")
    if os.path.exists(out):
        raise SystemExit(f"{out!r} exists: choose a new folder")
    with open(config_path) as f:
        saved = json.load(f)
    edit(saved)
    saved[source_key] = os.path.normpath(source)
    os.makedirs(out)
    shutil.copytree(os.path.join(source, "checkpoints"), os.path.join(out, "checkpoints"))
    with open(os.path.join(out, "config.json"), "w") as f:
        json.dump(saved, f, indent=2)
    return out


def mirror_agent(source: str, out: str) -> str:
    """Write OUT as SOURCE's config.json (mirror_symmetric set) and checkpoints/; returns out."""
    def edit(saved):
        if saved["train"].get("mirror_symmetric", False):
            raise SystemExit(f"{source!r} is mirror-symmetric already")
        saved["train"]["mirror_symmetric"] = True

    return copy_agent(source, out, edit, "mirrored_from")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    print(mirror_agent(sys.argv[1], sys.argv[2]))
