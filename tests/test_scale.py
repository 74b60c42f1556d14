"""Scale-out: the same numbers on any scheduler and chunking, a real LocalCluster, a lost worker, sweeps."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hamlab.cli import main
from hamlab.errors import ConfigError
from hamlab.experiments import scheduler as sch
from hamlab.experiments.protocols import Protocol, load_protocol
from hamlab.experiments.robustness import robustness
from hamlab.experiments.sweep import load_spec, run_sweep
from hamlab.params import RigParams


def short(duration_s: float = 0.6) -> Protocol:
    return load_protocol("sine-0.1hz").model_copy(update={"duration_s": duration_s, "transient_s": 0.3})


def same(a: object, b: object) -> None:
    for f in ("max_error_deg", "rms_error_deg", "max_abs_input", "peak_pressure_pa", "tripped", "diverged"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_scheduler_values_are_checked(capsys: pytest.CaptureFixture[str]) -> None:
    assert sch.parse_scheduler("local") == "local"
    with pytest.raises(ConfigError, match=r"tcp://HOST:PORT"):
        sch.parse_scheduler("tcp://nohost")
    assert main(["robustness", "--scheduler", "udp://x:1"]) == 2
    err = capsys.readouterr()[1]
    assert "'--scheduler'" in err and "udp://x:1" in err


def test_chunking_does_not_change_the_numbers(rig: RigParams) -> None:
    whole = robustness(rig, "pid", "twin", protocol=short(), n=300, seed=5, progress=False, chunk_size=300)
    cut = robustness(rig, "pid", "twin", protocol=short(), n=300, seed=5, progress=False, chunk_size=37)
    same(whole.batch, cut.batch)
    assert np.all(np.isfinite(whole.batch.max_error_deg))


def test_plain_python_controllers_run_variant_by_variant(
    rig: RigParams, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A law with no compiled kernel runs in the plain loop, deterministic and chunk-independent."""
    compiled = robustness(rig, "pid", "thesis", protocol=short(), n=6, seed=2, progress=False)
    monkeypatch.setattr(sch, "is_compiled", lambda *a: False)
    plain = robustness(rig, "pid", "thesis", protocol=short(), n=6, seed=2, progress=False)
    plain2 = robustness(rig, "pid", "thesis", protocol=short(), n=6, seed=2, progress=False, chunk_size=4)
    same(plain.batch, plain2.batch)
    # Same plants, same law: only the noise draws differ (at most 0.05°), so the errors agree closely.
    np.testing.assert_allclose(plain.batch.max_error_deg, compiled.batch.max_error_deg, atol=0.05)


@pytest.fixture(scope="module")
def cluster() -> Iterator[sch.DaskScheduler]:
    pytest.importorskip("distributed")
    s = sch.make_scheduler("local", workers=2)
    assert isinstance(s, sch.DaskScheduler)
    try:
        yield s
    finally:
        s.close()


def test_local_cluster_gives_the_in_process_numbers(rig: RigParams, cluster: sch.DaskScheduler) -> None:
    assert cluster.n_workers == 2
    here = robustness(rig, "pid", "twin", protocol=short(), n=400, seed=7, progress=False)
    there = robustness(
        rig, "pid", "twin", protocol=short(), n=400, seed=7, progress=False, scheduler=cluster, chunk_size=50
    )  # 8 chunks over the 2 workers
    same(here.batch, there.batch)
    assert here.summary() == there.summary()
    # Every worker runs numba on one thread: the processes share the cores.
    assert set(cluster.client.run(lambda: os.environ["NUMBA_NUM_THREADS"]).values()) == {"1"}


def test_an_existing_cluster_by_address(rig: RigParams, cluster: sch.DaskScheduler) -> None:
    address = cluster.client.scheduler.address
    assert address.startswith("tcp://")
    here = robustness(rig, "pid", "thesis", protocol=short(), n=200, seed=1, progress=False)
    with sch.make_scheduler(address) as remote:
        assert remote.name == address and remote.n_workers == 2
        there = robustness(rig, "pid", "thesis", protocol=short(), n=200, seed=1, progress=False,
                           scheduler=remote, chunk_size=50)  # fmt: skip
    same(here.batch, there.batch)


def test_a_missing_extra_is_one_clear_line() -> None:
    with pytest.raises(sch.MissingExtraError, match=r"pip install 'hamlab\[scale\]'"):
        sch.require("hamlab_no_such_module", "hamlab sweep")


def test_a_killed_worker_loses_no_results(rig: RigParams, cluster: sch.DaskScheduler) -> None:
    P, y0s, _, noise = sch.sample_variants(rig, "twin", 800, spread=0.2, noise_max_deg=0.05, seed=9)
    ref = short().runs()[0][1]
    kw = dict(
        duration_s=0.6, initial_states=y0s, noise_std_rad=noise, seed=9, transient_s=0.3, progress=False
    )
    here = sch.simulate_variants(rig, "pid", "twin", ref, P, chunk_size=100, **kw)  # type: ignore[arg-type]
    pids = cluster.worker_pids()
    killed: list[int] = []

    def kill_one(_: int) -> None:  # after the first of 8 tasks: the others are queued or running
        if not killed:
            killed.append(next(iter(pids.values())))
            os.kill(killed[0], signal.SIGKILL)

    there = sch.simulate_variants(rig, "pid", "twin", ref, P, chunk_size=100, scheduler=cluster,
                                  on_result=kill_one, **kw)  # type: ignore[arg-type]  # fmt: skip
    assert killed and killed[0] not in cluster.worker_pids().values()
    same(here, there)


SPEC = """name = "load"
design = "grid"
plants = ["thesis"]
controllers = ["pid", "backstepping"]
protocols = ["sine-0.1hz"]
duration_s = 2.0
transient_s = 0.5
[fields]
"joint.load_mass_kg" = [0.5, 1.5]
"""


def test_sweep_writes_one_parquet_row_per_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "load.toml"
    spec.write_text(SPEC)
    code = main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--json"])
    stdout, err = capsys.readouterr()
    assert code == 0, err
    data = json.loads(stdout)
    t = pd.read_parquet(data["parquet"])
    assert len(t) == 4 and data["failed"] == 0 and set(t["status"]) == {"ok"}
    assert sorted(t["joint.load_mass_kg"].unique()) == [0.5, 1.5]
    assert {"max_error_deg", "rms_error_deg", "chattering", "controller", "protocol"} <= set(t.columns)
    # The load is the plant's and the model's (one preset): backstepping, which cancels the model,
    # tracks the same whatever the load (the sensor's quantisation sets its error), PID does not.
    bs = t[t["controller"] == "backstepping"]["max_error_deg"].to_numpy()
    pid = t[t["controller"] == "pid"]["max_error_deg"].to_numpy()
    assert bs.max() < 1.5 and abs(bs[0] - bs[1]) < 0.1
    assert abs(pid[0] - pid[1]) > abs(bs[0] - bs[1])
    assert {b["controller"] for b in data["best"]} == {"pid", "backstepping"}


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        ('design = "spiral"\n', "design"),
        ('[fields]\n"joint.no_such" = [1.0]\n', "fields.joint.no_such"),
        ("samples = 0\n", "samples"),
        ('controllers = ["pid", "pid"]\n', "controllers"),
    ],
)
def test_a_bad_spec_names_its_field(
    extra: str, field: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = tmp_path / "bad.toml"
    base = 'name = "bad"\n' + "".join(
        line + "\n" for line in ('plants = ["thesis"]',) if not extra.startswith(line.split(" ")[0])
    )
    spec.write_text(base + extra)
    assert main(["sweep", str(spec), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr()[1]
    assert f"'{field}" in err and err.count("\n") == 1


def test_random_design_is_seeded(tmp_path: Path) -> None:
    spec = tmp_path / "r.toml"
    spec.write_text(
        'name = "r"\ndesign = "random"\nsamples = 3\nseed = 4\nplants = ["thesis"]\n'
        'protocols = ["sine-0.1hz"]\nduration_s = 1.0\ntransient_s = 0.5\n'
        '[fields]\n"controller.pid.kp_n_per_rad" = { low = 100.0, high = 400.0, log = true }\n'
    )
    a, b = run_sweep(load_spec(spec), progress=False), run_sweep(load_spec(spec), progress=False)
    pd.testing.assert_frame_equal(a.table, b.table)
    kp = a.table["controller.pid.kp_n_per_rad"]
    assert kp.between(100.0, 400.0).all() and kp.nunique() == 3
