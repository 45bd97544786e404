"""Strict, validated configuration: one model per stage, composed into :class:`Config`.

Unknown keys are rejected with their full key path; units are in the key names. ``configs/default.yaml``
holds every key and equals ``sgm-odometry dump-config`` (a test checks this).

Adding a stage: define a ``_Strict`` model with defaults, add it as a field of :class:`Config`, then
regenerate the defaults file with ``python tools/write_default_config.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sgm_odometry.errors import ConfigError


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class DataConfig(_Strict):
    """Where labels come from and which points are read."""

    labels: Literal["ground_truth", "files", "predicted"] = Field(
        "ground_truth",
        description="ground_truth: sequences/XX/labels; files: labels_dir; predicted: built-in segmenter",
    )
    labels_dir: str | None = Field(None, description="directory of NNNNNN.label files (labels: files)")


class ClusterClassConfig(_Strict):
    """Euclidean clustering parameters of one instance class."""

    tolerance_m: float = Field(gt=0.0, le=10.0)
    min_points: int = Field(ge=1)


def _default_classes() -> dict[str, ClusterClassConfig]:
    spec = {
        "car": (0.5, 100),
        "truck": (0.5, 100),
        "other-vehicle": (0.5, 100),
        "sidewalk": (2.0, 300),
        "other-ground": (2.0, 300),
        "building": (2.0, 300),
        "fence": (0.5, 100),
        "vegetation": (2.0, 200),
        "trunk": (0.2, 50),
        "terrain": (2.0, 300),
        "pole": (0.2, 100),
        "traffic-sign": (0.2, 50),
    }
    return {k: ClusterClassConfig(tolerance_m=t, min_points=n) for k, (t, n) in spec.items()}


class SemanticsConfig(_Strict):
    """Semantic instances and their adjacency graph (paper §III-A, §III-B)."""

    classes: dict[str, ClusterClassConfig] = Field(
        default_factory=_default_classes,
        description="instance classes (SemanticKITTI train-class names) with clustering tolerance and minimum size",
    )
    max_range_m: float = Field(50.0, gt=0.0, description="points farther than this are not clustered")
    fps_points: int = Field(128, ge=8, le=4096, description="K points per instance by farthest point sampling")
    graph_knn: int = Field(10, ge=1, le=64, description="neighbours per node in the semantic adjacency graph")
    gt_match_radius_m: float = Field(1.0, gt=0.0, description="beta: GT correspondence radius after the GT transform")

    @field_validator("classes")
    @classmethod
    def _known_classes(cls, v: dict[str, ClusterClassConfig]) -> dict[str, ClusterClassConfig]:
        from sgm_odometry.labelmap import semantic_kitti

        known = set(semantic_kitti().train_names.values()) - {"unlabeled"}
        unknown = sorted(set(v) - known)
        if unknown:
            raise ValueError(f"unknown class name(s) {unknown}; use SemanticKITTI train classes: {sorted(known)}")
        if not v:
            raise ValueError("at least one instance class is required")
        return v


class Config(_Strict):
    """Root configuration."""

    data: DataConfig = Field(default_factory=DataConfig)
    semantics: SemanticsConfig = Field(default_factory=SemanticsConfig)


# --------------------------------------------------------------------------------------------------


def _deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "classes":
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _format_errors(source: str, err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        path = ".".join(str(p) for p in e["loc"]) or "<root>"
        if e["type"] == "extra_forbidden":
            parts.append(f"unknown key '{path}'")
        else:
            parts.append(f"'{path}': {e['msg']}")
    return f"{source}: invalid config: " + "; ".join(parts) + " (see configs/default.yaml for every key)"


def config_from_dict(data: dict[str, Any] | None, source: str = "<config>") -> Config:
    """Validate a (partial) config mapping merged over the defaults. Raises ConfigError."""
    defaults = Config().model_dump(mode="python")
    merged = _deep_merge(defaults, data or {})
    try:
        return Config.model_validate(merged)
    except ValidationError as err:
        raise ConfigError(_format_errors(source, err)) from None


def load_config(path: Path | str | None = None, overrides: dict[str, Any] | None = None) -> Config:
    """Defaults, merged with the YAML file at ``path`` (if any), merged with ``overrides`` (if any)."""
    data: dict[str, Any] = {}
    source = "<defaults>"
    if path is not None:
        path = Path(path)
        source = str(path)
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            loaded = yaml.safe_load(path.read_text())
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f":{mark.line + 1}" if mark is not None else ""
            raise ConfigError(f"{path}{where}: not valid YAML ({getattr(err, 'problem', err)})") from None
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"{path}: top level must be a mapping of sections (data:, semantics:, ...)")
        data = loaded
    if overrides:
        data = _deep_merge(data, overrides)
    return config_from_dict(data, source)


def dump_config(config: Config) -> str:
    """The config as YAML text, every key, in declaration order."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False, default_flow_style=False)
