"""`distrecon animate` as a user runs it: a short run, then its GIF, frame count as promised."""

import subprocess
import sys

import pytest
from PIL import Image

from distrecon.cli import main


def distrecon(*args):
    return subprocess.run([sys.executable, "-m", "distrecon", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.slow
def test_animate_a_short_run_gives_the_expected_frames(tmp_path, capsys):
    run = distrecon("run", "reconnect2", "--duration", "3", "--out", tmp_path / "r2", "-q")
    assert run.returncode in (0, 3), run.stderr  # 3: the 3 s run ends before its window is judged
    proc = distrecon("animate", tmp_path / "r2", "--fps", "5", "--width", "320", "--json")
    assert proc.returncode == 0, proc.stderr
    gif = tmp_path / "r2" / "figures" / "animation.gif"
    assert str(gif) in proc.stdout and '"frames": 16' in proc.stdout
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 16  # 3 s x 5 fps / speed 1, + the frame at t = 0
        assert im.size[0] == 320
    # half speed in a file named by the user: twice the frames (in process: the same verb, cheaper)
    assert main(["animate", str(tmp_path / "r2"), "--fps", "5", "--speed", "0.5", "--width", "160", "-q",
                 "--out", str(tmp_path / "slow.gif")]) == 0
    with Image.open(tmp_path / "slow.gif") as im:
        assert im.n_frames == 31
    # a format it cannot write: one line, exit 2
    assert main(["animate", str(tmp_path / "r2"), "--out", str(tmp_path / "a.avi")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("distrecon: ") and "a.avi" in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.slow
def test_animate_refuses_what_is_not_a_trace_in_one_line(tmp_path):
    bogus = tmp_path / "trace.mcap"
    bogus.write_text("not a trace\n")
    proc = distrecon("animate", bogus)
    assert proc.returncode == 2
    assert proc.stderr.startswith("distrecon: ") and len(proc.stderr.strip().splitlines()) == 1, proc.stderr

