from pathlib import Path

import pytest
import yaml

from sgm_odometry.config import Config, dump_config, load_config
from sgm_odometry.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


def test_default_yaml_equals_dump() -> None:
    on_disk = yaml.safe_load((REPO / "configs" / "default.yaml").read_text())
    assert on_disk == yaml.safe_load(dump_config(Config())), "regenerate with: python tools/write_default_config.py"


def test_default_yaml_loads_and_every_key_present() -> None:
    cfg = load_config(REPO / "configs" / "default.yaml")
    assert cfg == Config()


def test_partial_file_merges(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text("semantics:\n  max_range_m: 40\n  classes:\n    car: {tolerance_m: 0.4, min_points: 80}\n")
    cfg = load_config(p)
    assert cfg.semantics.max_range_m == 40.0
    assert list(cfg.semantics.classes) == ["car"]  # the class set is replaced, not merged
    assert cfg.semantics.fps_points == Config().semantics.fps_points


@pytest.mark.parametrize(
    "text, needle",
    [
        ("semantics:\n  max_rnage_m: 3\n", "unknown key 'semantics.max_rnage_m'"),
        ("semantcs: {}\n", "unknown key 'semantcs'"),
        ("semantics:\n  classes:\n    car: {tolerance_m: 0.5, min_points: 1, extra: 2}\n", "semantics.classes.car.extra"),
        ("semantics:\n  classes:\n    carr: {tolerance_m: 0.5, min_points: 1}\n", "carr"),
        ("semantics:\n  max_range_m: -1\n", "semantics.max_range_m"),
        ("semantics:\n  fps_points: many\n", "semantics.fps_points"),
        ("data:\n  labels: guess\n", "data.labels"),
        ("- a\n- b\n", "top level must be a mapping"),
        ("semantics: [\n", "not valid YAML"),
    ],
)
def test_bad_configs(tmp_path: Path, text: str, needle: str) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(p)
    msg = str(info.value)
    assert needle in msg and str(p) in msg and "\n" not in msg


def test_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")
