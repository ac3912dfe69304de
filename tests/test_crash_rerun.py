"""CI survives a crashed test worker: the project's pytest configuration (pyproject.toml) runs
a test whose process crashes once more in a fresh worker and names it; a test that crashes
twice, and an ordinary failure, still fail (issue 39: XLA segfaulted at random while
compiling)."""

import os
import subprocess
import sys
import textwrap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

INNER = textwrap.dedent("""
    import os, signal, time

    def _crash_once(marker):
        if not os.path.exists(marker):
            open(marker, "w").close()
            os.kill(os.getpid(), signal.SIGSEGV)

    def test_crashes_once():
        _crash_once({once!r})

    def test_crashes_always():
        # after the other crash, not with it: when both workers crash at one moment,
        # pytest-rerunfailures under xdist has reported the second crash failed without its
        # rerun (a fresh-clone CI, 2026-12-24) -- a crash of two tests at once is not the case
        # this configuration is for, one test crashing while the other worker goes on is
        for _ in range(100):
            if os.path.exists({once!r}):
                break
            time.sleep(0.1)
        time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGSEGV)

    def test_fails():
        assert False, "an ordinary failure"

    def test_passes():
        pass
""")


def test_a_crashed_worker_reruns_its_test_once(tmp_path):
    path = tmp_path / "test_inner.py"
    path.write_text(INNER.format(once=str(tmp_path / "crashed")))
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-n", "2", "-p", "no:cacheprovider",
         "-c", os.path.join(ROOT, "pyproject.toml"), "--rootdir", str(tmp_path), str(path)],
        capture_output=True, text=True, cwd=tmp_path, timeout=300)
    out = done.stdout + done.stderr
    assert done.returncode == 1, out
    last = [line for line in done.stdout.splitlines() if line.strip()][-1]
    assert "2 failed, 2 passed, 2 rerun" in last, out
    assert "RERUN test_inner.py::test_crashes_always" in out, out
    assert "RERUN test_inner.py::test_crashes_once" in out, out
    assert "PASSED test_inner.py::test_crashes_once" in out, out
    assert "FAILED" in out and "test_crashes_always" in out and "test_fails" in out, out
    # the ordinary failure ran once: no rerun line names it
    assert not any("RERUN" in line and "test_fails" in line for line in out.splitlines()), out
