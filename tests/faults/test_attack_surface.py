"""Inputs as an attack surface: configurations are data, never code.

- Every YAML graphloc reads goes through ``yaml.safe_load``: a ``!!python/object/apply``
  tag raises ConfigError and executes nothing (configuration, robot_localization file,
  static transform file, scenario).
- No pickle, eval or exec anywhere in graphloc (grepped; allow-list below, with reasons).
- Paths inside a configuration are resolved relative to that file, whatever the cwd.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from graphloc.config import load_config
from graphloc.config.loader import load_static_transforms
from graphloc.errors import ConfigError

PACKAGE = Path(__file__).resolve().parents[2] / "graphloc"
HUSKY = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "robot_localization"


def _payload(marker: Path) -> str:
    return f"!!python/object/apply:os.system ['touch {marker}']"


SENSORS = """sensors:
  - name: imu
    kind: imu
    topic: /imu
"""


@pytest.mark.parametrize("where", ["top", "value", "robot_localization", "static_transforms",
                                   "scenario"])
def test_python_tags_raise_config_error_and_execute_nothing(tmp_path, where):
    marker = tmp_path / "executed"
    bad = tmp_path / "bad.yaml"
    cfg = tmp_path / "config.yaml"
    if where == "top":
        bad.write_text(_payload(marker) + "\n")
        load = lambda: load_config(bad)  # noqa: E731
    elif where == "value":
        bad.write_text(SENSORS + f"datum: {_payload(marker)}\n")
        load = lambda: load_config(bad)  # noqa: E731
    elif where == "robot_localization":
        bad.write_text(f"ekf_filter_node:\n  ros__parameters:\n    frequency: {_payload(marker)}\n")
        cfg.write_text("robot_localization: bad.yaml\n")
        load = lambda: load_config(cfg)  # noqa: E731
    elif where == "static_transforms":
        bad.write_text(f"static_transforms:\n  - {_payload(marker)}\n")
        cfg.write_text(SENSORS + "static_transforms_file: bad.yaml\n")
        load = lambda: load_config(cfg)  # noqa: E731
    else:
        from graphloc.sim.scenarios import load_scenario

        bad.write_text(f"description: {_payload(marker)}\nscript: [stop]\n")
        load = lambda: load_scenario(bad)  # noqa: E731
    with pytest.raises(ConfigError) as err:
        load()
    assert "bad.yaml" in str(err.value)
    assert not marker.exists(), "a YAML tag executed a command"


def test_static_transform_file_with_python_tag(tmp_path):
    marker = tmp_path / "executed"
    bad = tmp_path / "tf.yaml"
    bad.write_text(f"static_transforms: {_payload(marker)}\n")
    with pytest.raises(ConfigError):
        load_static_transforms(bad)
    assert not marker.exists()


# Code that turns data into code. A legitimate use goes into ALLOWED with its reason.
FORBIDDEN = {
    "pickle": re.compile(r"\b(c?pickle|dill|cloudpickle|marshal|shelve)\b"),
    "eval(": re.compile(r"(?<![\w.])eval\s*\("),
    "exec(": re.compile(r"(?<![\w.])exec\s*\("),
    "yaml.load(": re.compile(r"\byaml\.load\s*\("),
    "yaml.unsafe_load": re.compile(r"\byaml\.(unsafe_load|full_load|load_all)\b"),
    "Loader=yaml.Loader": re.compile(r"Loader\s*=\s*(yaml\.)?(Unsafe|Full)?Loader\b"),
    "__import__": re.compile(r"\b__import__\s*\("),
    "os.system": re.compile(r"\bos\.(system|popen)\s*\("),
    "shell=True": re.compile(r"shell\s*=\s*True"),
}
# (path relative to graphloc/, forbidden key): why it is fine. Empty: no legitimate use.
ALLOWED: dict[tuple[str, str], str] = {}


def test_no_code_from_data_in_the_package():
    hits = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = str(path.relative_to(PACKAGE))
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            code = line.split("#", 1)[0]
            for key, pattern in FORBIDDEN.items():
                if pattern.search(code) and (rel, key) not in ALLOWED:
                    hits.append(f"graphloc/{rel}:{n}: {key}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_the_grep_finds_what_it_looks_for():
    """The patterns are not vacuous: each flags its own example and spares safe code."""
    flagged = {"pickle": "import pickle", "eval(": "x = eval(text)", "exec(": "exec(code)",
               "yaml.load(": "yaml.load(f)", "yaml.unsafe_load": "yaml.unsafe_load(f)",
               "Loader=yaml.Loader": "yaml.load(f, Loader=yaml.Loader)",
               "__import__": "__import__('os')", "os.system": "os.system(cmd)",
               "shell=True": "run(cmd, shell=True)"}
    for key, example in flagged.items():
        assert FORBIDDEN[key].search(example), key
    for safe in ("yaml.safe_load(text)", "ast.literal_eval(s)", "model.eval()",
                 "Loader=yaml.SafeLoader"):
        assert not any(p.search(safe) for p in FORBIDDEN.values()), safe


def test_config_paths_are_relative_to_the_file_not_the_cwd(tmp_path, monkeypatch):
    """config/husky.yaml's two keys, robot_localization: and static_transforms_file:, name
    files beside it; loading it from another directory finds the same files."""
    conf = tmp_path / "vehicle" / "conf"
    (conf / "params").mkdir(parents=True)
    (conf / "params" / "ekf.yaml").write_text((HUSKY / "husky_bag1_ekf.yaml").read_text())
    (conf / "params" / "tf.yaml").write_text((HUSKY / "husky_bag1_expected.yaml").read_text())
    (conf / "robot.yaml").write_text(
        "robot_localization: params/ekf.yaml\nstatic_transforms_file: params/tf.yaml\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # The same names in the cwd would be picked up by a cwd-relative loader: a decoy.
    (elsewhere / "params").mkdir()
    (elsewhere / "params" / "ekf.yaml").write_text("not: [a robot_localization file\n")
    monkeypatch.chdir(elsewhere)
    for path in (conf / "robot.yaml", Path("..") / "vehicle" / "conf" / "robot.yaml"):
        config = load_config(path)
        assert {s.name for s in config.sensors} == {"imu0", "odom0"}
        assert any(t.child == "imu_link" for t in config.static_transforms)

    # A file that is not there is named by its resolved path.
    (conf / "broken.yaml").write_text("robot_localization: params/missing.yaml\n")
    with pytest.raises(ConfigError) as err:
        load_config(conf / "broken.yaml")
    assert str((conf / "params" / "missing.yaml").resolve()) in str(err.value)
