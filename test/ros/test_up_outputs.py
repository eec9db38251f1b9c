"""``ehs up`` on a full disk (issue 25): no metrics.json, no run.mcap under its final name, no
torn part file; what the recorder (or the in-process loop's streamer) wrote stays readable in
run.incomplete.mcap."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from ehs_sim.log.reader import read_log  # noqa: E402

EHS = Path(sys.prefix) / "bin" / "ehs"


@pytest.mark.parametrize(
    "driver", [[], ["--driver", "sim"]], ids=["recorder", "in-process streamer"]
)
def test_a_full_disk_under_ehs_up_leaves_nothing_that_looks_complete(ros_env, tmpfs, reap, driver):
    out = tmpfs("disk", "size=2m") / "run"  # the log outgrows it in about a second
    cmd = [str(EHS), "up", *driver, "--duration", "5", "--no-plots", "--quiet", "--out", str(out)]
    p = subprocess.Popen(cmd, env=os.environ.copy(), start_new_session=True, text=True,
                         stderr=subprocess.PIPE)  # fmt: skip
    reap(p)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2, err
    assert "No space left on device" in err and "Traceback" not in err.splitlines()[-1]
    names = sorted(path.name for path in out.iterdir())
    assert not {"metrics.json", "metrics.partial.json", "run.mcap"} & set(names), names
    assert not [n for n in names if n.endswith((".partial", ".part.npz"))], names
    assert "run.incomplete.mcap" in names, names
    data = read_log(out / "run.incomplete.mcap")
    assert data.problems and data.count("/ehs/angle") > 0
