"""`vesph bench`: what its table and JSON say was measured, its options' one-line errors,
and the provenance of its results."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys

import pytest

from vesph.cli import main
from test_cli_robustness import argparse_error  # tests/ is on sys.path (pytest)

# The smallest bench that runs: a 2k sphere, one step, no warm-up.
TINY = ["--sizes", "2k", "--backends", "cpu", "--steps", "1", "--warmup", "0"]


def one_line_error(capsys, code: int) -> str:
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def bench(*argv: str, env: dict | None = None, preexec_fn=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vesph.cli", "bench", *argv],
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})}, preexec_fn=preexec_fn)


def test_results_file_is_never_left_half_written(tmp_path):
    # A results file cut short (disk full, killed mid-write): the file of the last bench
    # stays whole and no temp file is left. RLIMIT_FSIZE makes any write past 256 bytes fail.
    out = tmp_path / "b.json"
    old = json.dumps({"results": []})
    out.write_text(old)

    def small_files():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG, not death by the signal
        resource.setrlimit(resource.RLIMIT_FSIZE, (256, 256))

    r = bench(*TINY, "--json", str(out), preexec_fn=small_files)
    assert r.returncode == 2 and "b.json" in r.stderr, r.stderr
    assert out.read_text() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.json"]


def test_auto_backend_rows_are_the_backend_that_ran(tmp_path):
    # --backends auto: the row, its printed line and --cpu-steps go by the backend that ran
    # (the line said "2k auto", and a CPU row under auto took --steps, not --cpu-steps).
    from vesph.simulation import resolve_backend

    ran = resolve_backend("auto")
    out = tmp_path / "b.json"
    r = bench("--sizes", "2k", "--backends", "auto", "--steps", "2", "--cpu-steps", "1",
              "--warmup", "0", "--json", str(out))
    assert r.returncode == 0, r.stderr
    row = json.loads(out.read_text())["results"][0]
    assert row["backend"] == ran and row["steps"] == (1 if ran == "cpu" else 2)
    assert f"2k {ran}: " in r.stdout


@pytest.mark.parametrize("backends, words", [
    ("cpu,cpu", "twice"),  # timed twice, one row hidden behind the other in the speed-up
    ("", "unknown backend ''"),  # an unset variable: it ran every backend found
    ("cpu,gpu", "unknown backend 'gpu'"),
])
def test_bad_backends_are_one_line(capsys, tmp_path, backends, words):
    out = tmp_path / "b.json"
    code = main(["bench", *TINY, "--backends", backends, "--json", str(out)])
    err = one_line_error(capsys, code)
    assert "--backends" in err and words in err
    assert "ms/step" not in capsys.readouterr().out and not out.exists()


def test_cuda_without_a_gpu_is_one_line(capsys, tmp_path):
    from vesph.simulation import available_backends

    if "cuda" in available_backends():
        pytest.skip("a CUDA GPU is here")
    code = main(["bench", *TINY, "--backends", "cuda", "--json", str(tmp_path / "b.json")])
    assert "backend 'cuda' is not available" in one_line_error(capsys, code)


@pytest.mark.parametrize("option", ["--steps", "--warmup", "--cpu-steps", "--threads"])
def test_counts_past_the_cores_int_are_one_line(capsys, tmp_path, option):
    # The core takes a C int: 2^31 steps ended in a TypeError and its traceback.
    err = argparse_error(capsys, ["bench", *TINY, option, str(2**31),
                                  "--json", str(tmp_path / "b.json")])
    assert option in err and "2147483647" in err


@pytest.mark.parametrize("argv, words", [
    (["--sizes", ""], "particle count ''"),  # an unset variable: it ran the whole Table 1
    (["--json", ""], "--json is empty"),  # an unset variable: it wrote ./bench.json
    (["--dambreak-particles", "5M"], "--case dambreak"),  # ignored: the spheres were timed
    (["--dambreak-particles", "5M", "--case", "control"], "--case dambreak"),
    (["--dambreak-particles", "", "--case", "dambreak"], "particle count ''"),  # ran 1.37M
    (["--dambreak-particles", "1M,2M", "--case", "dambreak"], "is one size"),  # kept 1M
    (["--sizes", "100k,100000"], "names a size twice"),  # timed twice, one row kept
])
def test_empty_and_conflicting_options_are_one_line(capsys, tmp_path, monkeypatch, argv,
                                                    words):
    import vesph.bench

    timed = []
    monkeypatch.setattr(vesph.bench, "measure", lambda *a, **k: timed.append(a) or {})
    monkeypatch.chdir(tmp_path)
    rest = ["--backends", "cpu", "--steps", "1", "--warmup", "0"]
    if "--json" not in argv:
        rest += ["--json", str(tmp_path / "b.json")]
    code = main(["bench", *rest, *argv])
    assert words in one_line_error(capsys, code)
    assert not timed and not list(tmp_path.iterdir())


def fake_measure(scene, backend, steps, warmup, threads=None, settle=0.0):
    """measure()'s row without the run (a 1M sphere is not timed in a test)."""
    return {"backend": backend, "device": "test", "fluid": 1, "boundary": 1, "steps": steps,
            "warmup": warmup, "ms_median": 1.0, "ms_p10": 1.0, "ms_p90": 1.0, "ms_mean": 1.0,
            "stages_ms_mean": {}, "bytes_per_particle": 1.0}


def test_size_labels_are_stripped_and_matched_to_table1(capsys, tmp_path, monkeypatch):
    # "1000000, 100K": the label kept its space, and sizes written otherwise than Table 1's
    # names lost the paper's column (the same spheres: dp comes from the count).
    import vesph.bench

    monkeypatch.setattr(vesph.bench, "measure", fake_measure)
    out = tmp_path / "b.json"
    code = main(["bench", "--sizes", "1000000, 100K", "--backends", "cpu", "--json", str(out)])
    assert code == 0
    assert [r["size"] for r in json.loads(out.read_text())["results"]] == ["1000000", "100K"]
    rows = [line for line in capsys.readouterr().out.splitlines() if "│ test " in line]
    assert len(rows) == 2 and "5368" in rows[0] and "461" in rows[1], rows


def test_settings_of_the_environment_are_recorded(tmp_path):
    # VESPH_* knobs and OpenMP settings change the code timed; the JSON said nothing of
    # them (device_all.sh's A/B files of one commit were indistinguishable).
    out = tmp_path / "b.json"
    env = {"VESPH_GRID_REACH": "3", "OMP_WAIT_POLICY": "passive", "VESPH_CPU_LANES": "0"}
    r = bench(*TINY, "--json", str(out), env=env)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert {k: data["env"].get(k) for k in env} == env
    from vesph import __version__

    assert data["version"] == __version__
    line = next(line for line in r.stdout.splitlines() if line.startswith("settings: "))
    assert all(f"{k}={v}" in line.split() for k, v in env.items()), line


def test_commit_of_an_install_inside_a_checkout(tmp_path, monkeypatch):
    # An installed package (a .venv ignored by the checkout it sits in) took that checkout's
    # HEAD even when installed from another commit: its results named the wrong commit.
    import shutil

    import vesph.provenance as provenance

    monkeypatch.delenv("VESPH_COMMIT", raising=False)
    repo = tmp_path / "repo"
    (repo / "python" / "vesph").mkdir(parents=True)
    (repo / "python" / "vesph" / "__init__.py").write_text("x = 1\n")
    (repo / ".gitignore").write_text(".venv/\n")

    def git(*args: str) -> str:
        return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
                              cwd=repo, capture_output=True, text=True, check=True).stdout
    git("init", "-q")
    git("add", "-A")
    git("commit", "-qm", "one")
    head = git("rev-parse", "--short", "HEAD").strip()
    site = repo / ".venv" / "site" / "vesph"
    shutil.copytree(repo / "python" / "vesph", site)
    (site / "_build.py").write_text("MARCH = ''\n")  # the build's own file
    monkeypatch.setattr(provenance, "__file__", str(site / "provenance.py"))
    assert provenance.git_commit() == head  # installed from this tree as it is
    (site / "__init__.py").write_text("x = 0\n")  # installed from another commit
    assert provenance.git_commit() == "unknown"
    monkeypatch.setenv("VESPH_COMMIT", "abc1234")
    assert provenance.git_commit() == "abc1234"


def test_table_says_which_steps_were_timed(capsys, tmp_path, monkeypatch):
    # The table gave no step counts (--cpu-steps makes them differ by row) nor --settle's
    # start: a median of 5 steps after the landing read as Table 1's.
    import vesph.bench

    monkeypatch.setattr(vesph.bench, "measure", fake_measure)
    code = main(["bench", "--sizes", "2k", "--backends", "cpu", "--steps", "7", "--cpu-steps",
                 "5", "--warmup", "3", "--settle", "0.25", "--json", str(tmp_path / "b.json")])
    assert code == 0
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if "size" in line and "fluid" in line)
    row = next(line for line in out.splitlines() if "│ test " in line)
    cells = [c.strip() for c in row.strip("│").split("│")]
    names = [c.strip() for c in header.strip("┃").split("┃")]
    assert cells[names.index("steps")] == "5 after 3"
    assert "timed from t = 0.25 s" in out


@pytest.mark.parametrize("option", ["--threads", "--cpu-steps"])
def test_cpu_options_without_the_cpu_backend_are_one_line(capsys, tmp_path, monkeypatch,
                                                         option):
    # --backends cuda --threads 8: the option was ignored, the rows as if it had not been
    # given. (The GPU is faked: the check comes before any run.)
    import vesph.bench

    monkeypatch.setattr(vesph.bench, "resolve_backend", lambda b: b)
    monkeypatch.setattr(vesph.bench, "check_memory", lambda scene, b: None)
    monkeypatch.setattr(vesph.bench, "measure", fake_measure)
    code = main(["bench", "--sizes", "2k", "--backends", "cuda", option, "2",
                 "--json", str(tmp_path / "b.json")])
    err = one_line_error(capsys, code)
    assert option in err and "CPU backend" in err
