"""workflows/periodic_comparison.py: reading a study's run_all.log for its command and total time."""
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "workflows"))
import periodic_comparison as pc  # noqa: E402


def test_run_all_log_gives_the_command_and_the_last_elapsed_time(tmp_path):
    """A log as run_all.py writes it: the first message is the command, the last line's
    bracket the elapsed seconds of the whole study."""
    log = tmp_path / "run_all.log"
    log.write_text("2026-12-18 22:29:55 [    0.0 s] run_all --preset paper --cores 2 --out x\n"
                   "2026-12-18 22:29:56 [    0.5 s] preparation on 2 MPI rank(s)\n"
                   "a line from elsewhere\n"
                   "2026-12-18 23:07:29 [ 2253.4 s] report: x/report.md\n")
    assert pc.run_all_log(log) == ("run_all --preset paper --cores 2 --out x", 2253.4)


def test_a_missing_or_foreign_log_is_unknown_not_zero(tmp_path):
    """No log, or one with no run_all lines: no command and an unknown (nan) time, which the
    report's table shows as '-'."""
    cmd, t = pc.run_all_log(tmp_path / "absent.log")
    assert cmd is None and math.isnan(t)
    (tmp_path / "other.log").write_text("nothing here\n")
    cmd, t = pc.run_all_log(tmp_path / "other.log")
    assert cmd is None and math.isnan(t)
    assert pc._minutes(t) == "-" and pc._minutes(90.0) == "1.5"
