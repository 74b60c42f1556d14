"""Everyday-use hardening: every bad input to protocols, presets, run directories and the
experiment CLI gives one clear line (never a traceback, a hang or silence), usage errors
exit 2, the rest 1, and recorded data is never lost."""

from __future__ import annotations

import json
import os
import re
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from hamlab import ConfigError, load_preset
from hamlab.cli import cli, main
from hamlab.errors import DataError, HamlabError
from hamlab.experiments.compare import compare_controllers
from hamlab.experiments.protocols import MAX_SAMPLES, Protocol, load_protocol
from hamlab.experiments.runs import check_rerun, rerun, run_protocol
from hamlab.params.base import SEED_MAX, check_seed, config_error

SETTINGS = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
SHORT = (
    'name = "short"\nduration_s = 2.0\ntransient_s = 0.5\n[reference]\nkind = "step"\namplitude_deg = 5.0\n'
)


def cli_run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hamlab: error: ")
    assert "Traceback" not in err
    return lines[0]


def write(path: Path, text: str | bytes) -> Path:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, "utf-8")
    return path


LOADERS: list[tuple[str, Callable[[Path], Any]]] = [("protocol", load_protocol), ("preset", load_preset)]


# 1. files that are not UTF-8, nested thousands deep, with names too long


@pytest.mark.parametrize(("what", "load"), LOADERS)
@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b'name = "caf\xe9"\n', "not a UTF-8 text file"),
        (b"\xff\xfe[\x00", "not a UTF-8 text file"),
        ("a = " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
        ("a = " + "[" * 100 + "]" * 100 + "\n", "nested too deeply"),
        ("x = {" * 3000 + "}" * 3000 + "\n", "nested too deeply"),
    ],
)
def test_unreadable_files_give_one_line_naming_the_file(
    tmp_path: Path, what: str, load: Callable[[Path], Any], content: str | bytes, needle: str
) -> None:
    f = write(tmp_path / "bad.toml", content)
    with pytest.raises(ConfigError, match=needle) as info:
        load(f)
    assert "bad.toml" in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(("what", "load"), LOADERS)
def test_paths_too_long_or_not_files_give_one_line(
    tmp_path: Path, what: str, load: Callable[[Path], Any]
) -> None:
    with pytest.raises(ConfigError, match="cannot be read: File name too long") as info:
        load(tmp_path / ("x" * 300 + ".toml"))
    assert len(str(info.value)) < 300
    with pytest.raises(ConfigError, match=f"{what} file .* is a directory"):
        load(tmp_path)
    with pytest.raises(ConfigError, match="does not exist"):
        load(tmp_path / "missing.toml")


def test_a_utf8_bom_is_fine(tmp_path: Path) -> None:
    assert load_protocol(write(tmp_path / "bom.toml", b"\xef\xbb\xbf" + SHORT.encode())).name == "short"


@SETTINGS
@given(st.binary(max_size=400))
def test_any_bytes_as_a_protocol_file_load_or_give_one_line(tmp_path: Path, raw: bytes) -> None:
    f = write(tmp_path / "fuzz.toml", raw)
    try:
        load_protocol(f)
    except ConfigError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 3000


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
    max_leaves=20,
)


@SETTINGS
@given(
    st.dictionaries(
        st.sampled_from(["name", "duration_s", "transient_s", "frequencies_hz", "description", "bogus"]),
        json_values,
        max_size=3,
    ),
    st.dictionaries(
        st.sampled_from(
            ["kind", "amplitude_deg", "hold_s", "seed", "frequency_hz", "low_deg", "transition_s"]
        ),
        json_values,
        max_size=3,
    ),
)
def test_any_field_values_validate_or_give_one_short_line(top: dict[str, Any], ref: dict[str, Any]) -> None:
    data: dict[str, Any] = {"name": "p", "duration_s": 20.0, "transient_s": 1.0}
    data |= top
    data["reference"] = {"kind": "prbs", "amplitude_deg": 5.0, "hold_s": 2.0} | ref
    try:
        proto = Protocol.model_validate(data)
    except ValidationError as exc:
        msg = str(config_error(exc, "p.toml"))
        assert "\n" not in msg and len(msg) < 1500
    else:
        assert proto.duration_s <= 1e4 and proto.runs()


# 2. seeds: an integer in [0, 2**32 - 1] everywhere, anything else refused clearly


@SETTINGS
@given(st.integers(min_value=-(2**70), max_value=2**70) | st.booleans() | st.floats() | st.text(max_size=4))
def test_the_seed_rule(seed: object) -> None:
    ok = isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed <= SEED_MAX
    if ok:
        assert check_seed(seed) == seed
    else:
        with pytest.raises(
            ConfigError, match=r"seed = .* is invalid: a seed is an integer in \[0, 4294967295\]"
        ):
            check_seed(seed)


@pytest.mark.parametrize("command", [["run", "step"], ["robustness"]])
@pytest.mark.parametrize("seed", ["-1", "1.5", str(2**32)])
def test_bad_seed_flags_are_usage_errors(
    command: list[str], seed: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = cli_run([*command, "--seed", seed, "--out", str(tmp_path)], capsys)
    assert code == 2 and out == ""
    assert "'--seed'" in one_error_line(err)


def test_bad_seeds_in_protocols_and_the_api(tmp_path: Path) -> None:
    f = write(tmp_path / "p.toml", SHORT.replace('kind = "step"', 'kind = "prbs"\nhold_s = 1.0\nseed = -1'))
    with pytest.raises(ConfigError, match=r"field 'reference\.seed' = -1 is invalid: a seed is an integer"):
        load_protocol(f)
    with pytest.raises(ConfigError, match=r"seed = -1 is invalid"):
        run_protocol(short_proto(tmp_path), "pid", "twin", seed=-1)


def short_proto(tmp_path: Path) -> Protocol:
    return load_protocol(write(tmp_path / "short.toml", SHORT))


# 3. --out that cannot be a directory


@pytest.mark.parametrize(
    "command",
    [["run", "step"], ["compare"], ["robustness"], ["reproduce", "thesis"]],
)
def test_out_that_cannot_be_a_directory_is_a_usage_error(
    command: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a_file = write(tmp_path / "file.txt", "keep me\n")
    for out, needle in (
        (os.devnull, "is not a directory"),
        (str(a_file / "sub"), "is a file"),
        (str(a_file), "is a file"),
        (str(tmp_path / ("y" * 300)), "too long"),
    ):
        code, stdout, err = cli_run([*command, "--out", out], capsys)
        line = one_error_line(err)
        assert code == 2 and stdout == "", line
        assert "'--out'" in line and needle in line
    assert a_file.read_text() == "keep me\n"


# 4. absurd sizes are refused at load time, naming the field and the limit


@pytest.mark.parametrize(
    ("replace", "needle"),
    [
        (
            ("duration_s = 2.0", "duration_s = 1e9"),
            r"field 'duration_s' = 1000000000\.0 is invalid: at most 10000 s",
        ),
        (
            ('kind = "step"', 'kind = "prbs"\nhold_s = 0.00015\ntransition_s = 0.0001'),
            "would change level .* times; at most 10000",
        ),
        (
            ("duration_s = 2.0", "duration_s = 2.0\nfrequencies_hz = [" + ", ".join(["0.1"] * 2) + "]"),
            "appear twice",
        ),
        (
            (
                "duration_s = 2.0",
                "duration_s = 2.0\nfrequencies_hz = [" + ", ".join(f"{i + 1}" for i in range(101)) + "]",
            ),
            "101 frequencies; at most 100",
        ),
        (("amplitude_deg = 5.0", "amplitude_deg = 1e6"), r"within ±360°"),
    ],
)
def test_absurd_protocols_are_refused_at_load_time(
    tmp_path: Path, replace: tuple[str, str], needle: str
) -> None:
    text = SHORT.replace(*replace)
    if "frequencies_hz" in text:
        text = text.replace('kind = "step"', 'kind = "sine"\nfrequency_hz = 0.1')
    with pytest.raises(ConfigError, match=needle) as info:
        load_protocol(write(tmp_path / "p.toml", text))
    assert "\n" not in str(info.value)


def test_too_many_samples_at_the_controllers_period_are_refused(tmp_path: Path) -> None:
    fine = load_preset("thesis", controller={"pid": {"sample_period_s": 1e-4}})
    proto = load_protocol(
        write(tmp_path / "p.toml", SHORT.replace("duration_s = 2.0", "duration_s = 1001.0"))
    )
    with pytest.raises(
        ConfigError, match=r"duration_s = 1001 s is 10,010,000 samples .* at most 10,000,000"
    ) as info:
        run_protocol(proto, "pid", "thesis", rig=fine)
    assert MAX_SAMPLES == 10**7 and "\n" not in str(info.value)
    fast = load_protocol(
        write(tmp_path / "f.toml", SHORT.replace('kind = "step"', 'kind = "sine"\nfrequency_hz = 600.0'))
    )
    with pytest.raises(ConfigError, match="Nyquist"):
        run_protocol(fast, "pid", "thesis")


# 5. rerun of edited or corrupted run directories


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("saved")
    (rec,) = run_protocol(short_proto(tmp), "pid", "twin", seed=7, out=tmp / "runs")
    assert rec.directory is not None
    return rec.directory


def copy_run(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    return dst


def test_a_saved_run_repeats_and_rerun_says_identical(
    saved_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec, diffs = check_rerun(saved_run)
    assert diffs == [] and rec.config["seed"] == 7
    code, out, err = cli_run(["rerun", str(saved_run), "--json"], capsys)
    assert code == 0 and err == "" and json.loads(out)["identical"] is True


def _edit_json(key: str, value: Any) -> Callable[[Path], None]:
    def edit(d: Path) -> None:
        cfg = json.loads((d / "config.json").read_text())
        if value is KeyError:
            del cfg[key]
        else:
            cfg[key] = value
        (d / "config.json").write_text(json.dumps(cfg))

    return edit


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (_edit_json("rig", KeyError), "missing key 'rig'"),
        (_edit_json("seed", -3), "seed = -3 is invalid"),
        (_edit_json("seed", "7"), "seed = '7' is invalid"),
        (_edit_json("controller", ["pid"]), r"controller = \['pid'\] is not one of"),
        (_edit_json("label", "elsewhere"), "run 'elsewhere' is not part of its protocol"),
        (_edit_json("protocol", {"name": "../../x"}), r"config\.json: protocol: field 'name'"),
        (_edit_json("rig", {"joint": 3}), r"config\.json: rig: "),
        (lambda d: (d / "config.json").write_text("[1, 2]"), "not a hamlab run configuration"),
        (lambda d: (d / "config.json").write_bytes(b'{"a": "\xff"}'), "not UTF-8"),
        (lambda d: (d / "config.json").write_text("[" * 100_000 + "]" * 100_000), "nested too deeply"),
        (lambda d: (d / "config.json").write_text("{"), "not valid JSON"),
        (lambda d: (d / "config.json").unlink(), "is not a run directory"),
        (lambda d: (d / "metrics.json").write_text("[1, 2]"), "recorded metrics are not a JSON object"),
        (lambda d: (d / "metrics.json").write_bytes(b"\xff"), "not UTF-8"),
        (lambda d: (d / "metrics.json").unlink(), r"metrics\.json: missing"),
    ],
)
def test_corrupted_run_directories_give_one_line_and_exit_1(
    saved_run: Path,
    tmp_path: Path,
    edit: Callable[[Path], None],
    needle: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    d = copy_run(saved_run, tmp_path / "run")
    edit(d)
    code, _, err = cli_run(["rerun", str(d)], capsys)
    assert code == 1
    assert re.search(needle, one_error_line(err)), err


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        ("max_error_deg", "max_error_deg: recorded"),
        ("settling_time_s", "settling_time_s: recorded"),
        ("extra_metric", "extra_metric: recorded"),
    ],
)
def test_rerun_exits_1_when_the_result_differs(
    saved_run: Path, tmp_path: Path, edit: str, needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    d = copy_run(saved_run, tmp_path / "run")
    m = json.loads((d / "metrics.json").read_text())
    m[edit] = (m.get(edit) or 0.0) + 1.0
    (d / "metrics.json").write_text(json.dumps(m))
    code, out, err = cli_run(["rerun", str(d)], capsys)
    assert code == 1 and "DIFFERENT" in out
    line = one_error_line(err)
    assert "the rerun differs from the recorded run" in line and needle in line


def test_rerun_of_a_missing_directory_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = cli_run(["rerun", str(tmp_path / "nowhere")], capsys)
    assert code == 2 and "does not exist" in one_error_line(err)
    with pytest.raises(ConfigError, match="not a run directory"):
        rerun(tmp_path)


# 6. names cannot escape --out; a controller is named once; recorded runs are kept


@pytest.mark.parametrize("name", ["../../evil", "/abs", "a/b", "..", ".", "", "a\nb", "x" * 65, "-flag", "é"])
def test_protocol_names_that_are_not_safe_directory_names_are_refused(tmp_path: Path, name: str) -> None:
    text = SHORT.replace('name = "short"', f"name = {json.dumps(name)}")
    with pytest.raises(ConfigError, match=r"field 'name' .* is invalid: a protocol name is 1 to 64") as info:
        load_protocol(write(tmp_path / "p.toml", text))
    assert "\n" not in str(info.value)


@SETTINGS
@given(st.text(max_size=70))
def test_any_accepted_name_stays_inside_out(tmp_path: Path, name: str) -> None:
    data = {
        "name": name,
        "duration_s": 2.0,
        "transient_s": 0.5,
        "reference": {"kind": "step", "amplitude_deg": 5.0},
    }
    try:
        proto = Protocol.model_validate(data)
    except ValidationError:
        return
    out = tmp_path / "out"
    for label, _ in proto.runs():
        target = (out / f"{label}__pid__twin").resolve()
        assert target.parent == out.resolve()


def test_evil_name_writes_nothing_outside_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = write(tmp_path / "evil.toml", SHORT.replace('name = "short"', 'name = "../../evil"'))
    code, _, err = cli_run(["run", str(f), "--out", str(tmp_path / "a" / "b")], capsys)
    assert code == 1 and "field 'name'" in one_error_line(err)
    assert not (tmp_path / "evil__backstepping__twin").exists() and not (tmp_path / "a").exists()


def test_duplicate_controllers_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = cli_run(["compare", "--controllers", "pid,backstepping,pid"], capsys)
    assert code == 2 and out == ""
    assert "'--controllers'" in (line := one_error_line(err)) and "pid given more than once" in line
    with pytest.raises(ConfigError, match="more than once"):
        compare_controllers(short_proto(tmp_path), ["pid", "pid"])


def test_a_different_run_never_overwrites_a_recorded_one(tmp_path: Path) -> None:
    proto = short_proto(tmp_path)
    out = tmp_path / "runs"
    (a,) = run_protocol(proto, "pid", "twin", out=out, seed=1)
    assert a.directory is not None
    recorded = (a.directory / "config.json").read_text()
    (b,) = run_protocol(proto, "pid", "twin", out=out, seed=2)
    assert b.directory is not None and b.directory != a.directory and b.directory.name.endswith("__2")
    assert (a.directory / "config.json").read_text() == recorded
    (c,) = run_protocol(proto, "pid", "twin", out=out, seed=1)  # the same run: refreshed in place
    assert c.directory == a.directory
    assert sorted(p.name for p in out.iterdir()) == ["short__pid__twin", "short__pid__twin__2"]


# 7. exit codes and help


@pytest.mark.parametrize("argv", [[], ["reproduce"]])
def test_a_group_without_a_subcommand_prints_its_help(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = cli_run(argv, capsys)
    assert code == 0 and err == ""
    assert out.startswith("Usage: hamlab") and "Commands:" in out


@pytest.mark.parametrize(
    ("argv", "code", "needle"),
    [
        (
            ["run", "step", "--preset", "nope"],
            2,
            "Invalid value for '--preset': preset 'nope' is not a built-in",
        ),
        (["run", "step", "--preset", "missing.toml"], 2, "preset file 'missing.toml' does not exist"),
        (["run", "nope"], 2, "protocol 'nope' is neither built in"),
        (
            ["compare", "--protocol", "nope.toml"],
            2,
            "Invalid value for '--protocol': protocol file 'nope.toml'",
        ),
        (["robustness", "--protocol", "nope"], 2, "Invalid value for '--protocol'"),
        (["reproduce", "thesis", "--out", "x", "--preset", "nope"], 2, "Invalid value for '--preset'"),
        (["compare", "--controllers", ""], 2, "expected names from"),
        (["robustness", "--tolerance", "inf"], 2, "inf is not a finite number"),
        (["robustness", "--protocol", "sweep", "-n", "2"], 1, "is a sweep"),
    ],
)
def test_exit_codes(argv: list[str], code: int, needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    got, out, err = cli_run(argv, capsys)
    assert got == code and out == ""
    assert needle in one_error_line(err)


def test_bad_file_content_is_a_data_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = write(tmp_path / "p.toml", SHORT.replace("duration_s = 2.0", "duration_s = -2.0"))
    code, _, err = cli_run(["run", str(f), "--out", str(tmp_path)], capsys)
    assert code == 1 and "field 'duration_s' = -2.0" in one_error_line(err)


# 8. a user's preset carries its own name


def test_a_copied_builtin_preset_takes_the_files_name(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, text, _ = cli_run(["presets", "thesis"], capsys)
    assert code == 0 and 'name = "thesis"' in text
    mine = write(tmp_path / "my-rig.toml", text)
    assert load_preset(mine).name == "my-rig"
    named = write(tmp_path / "other.toml", 'name = "lab-b"\n[joint]\nload_mass_kg = 1.5\n')
    assert load_preset(named).name == "lab-b"
    assert load_preset(write(tmp_path / "thesis.toml", text)).name == "thesis"


# 9. numpy RuntimeWarnings and multi-line messages never leak


@pytest.fixture
def scratch_commands() -> Any:
    added: list[str] = []

    def add(name: str, body: Callable[[], None]) -> None:
        cli.add_command(click.Command(name, callback=body))
        added.append(name)

    yield add
    for name in added:
        cli.commands.pop(name)


def test_runtime_warnings_and_trailing_newlines_never_reach_the_user(
    scratch_commands: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    def noisy() -> None:
        with np.errstate(all="warn"):
            np.log(np.zeros(3))
            np.mean(np.zeros(0))
        warnings.warn("two\nlines\n", UserWarning, stacklevel=1)
        raise DataError("Error tokenizing data. C error: Expected 2 fields in line 3, saw 3\n\n")

    scratch_commands("_noisy", noisy)
    with warnings.catch_warnings():
        warnings.simplefilter("default", UserWarning)  # as outside pytest, which makes them errors
        code, out, err = cli_run(["_noisy"], capsys)
    assert code == 1 and out == ""
    assert err.splitlines() == [
        "hamlab: warning: two; lines",
        "hamlab: error: Error tokenizing data. C error: Expected 2 fields in line 3, saw 3",
    ]


def test_an_empty_metrics_window_gives_null_effort_not_a_warning(tmp_path: Path) -> None:
    proto = load_protocol(
        write(tmp_path / "p.toml", SHORT.replace("transient_s = 0.5", "transient_s = 1.9995"))
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (rec,) = run_protocol(proto, "pid", "thesis")
    assert rec.metrics["control_effort"] is None and rec.metrics["force_effort_n"] is None


def test_unexpected_errors_are_one_line(scratch_commands: Any, capsys: pytest.CaptureFixture[str]) -> None:
    def broken() -> None:
        raise KeyError("oops")

    def unwritable() -> None:
        raise PermissionError(13, "Permission denied", "/root/x")

    scratch_commands("_broken", broken)
    scratch_commands("_unwritable", unwritable)
    code, _, err = cli_run(["_broken"], capsys)
    assert code == 1 and "internal error KeyError" in one_error_line(err)
    code, _, err = cli_run(["_unwritable"], capsys)
    assert code == 1 and one_error_line(err) == "hamlab: error: /root/x: Permission denied"
    assert issubclass(DataError, HamlabError)


# 10. every experiment command says what it wrote; run draws track.png


def test_run_prints_and_writes_its_files_and_a_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = write(tmp_path / "short.toml", SHORT)
    code, out, err = cli_run(["run", str(f), "--controller", "pid", "--out", str(tmp_path / "o")], capsys)
    assert code == 0, err
    d = tmp_path / "o" / "short__pid__twin"
    assert {p.name for p in d.iterdir()} == {"signals.csv", "metrics.json", "config.json", "track.png"}
    assert (d / "track.png").stat().st_size > 10_000
    for name in ("signals.csv", "metrics.json", "config.json", "track.png"):
        assert str(d / name) in out
    code, out, _ = cli_run(
        ["run", str(f), "--controller", "pid", "--out", str(tmp_path / "o"), "--json"], capsys
    )
    (entry,) = json.loads(out)["runs"]
    assert entry["png"] == str(d / "track.png") and str(d / "signals.csv") in entry["files"]


def test_compare_and_robustness_print_what_they_wrote(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = write(tmp_path / "short.toml", SHORT)
    code, out, err = cli_run(["compare", "--protocol", str(f), "--out", str(tmp_path / "c")], capsys)
    assert code == 0, err
    for path in ("compare.md", "compare.json", "compare.png", "runs/short__pid__twin"):
        assert str(tmp_path / "c" / path) in out and (tmp_path / "c" / path).exists()
    argv = ["robustness", "--protocol", str(f), "-n", "3", "--plant", "thesis", "--out", str(tmp_path / "r")]
    code, out, err = cli_run(argv, capsys)
    assert code == 0, err
    for name in ("robustness.png", "variants.csv", "robustness.json"):
        assert str(tmp_path / "r" / name) in out and (tmp_path / "r" / name).is_file()
