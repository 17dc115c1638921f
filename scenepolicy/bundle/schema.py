"""The serving contract of a bundle, stated once: the file names, the graph roles and their fixed
tensor names, and ``Manifest``, the pydantic model of ``manifest.json`` (``manifest_json_schema``
is its JSON Schema, committed as ``docs/bundle-manifest.schema.json``). The package docstring
(``scenepolicy.bundle``) describes the roles."""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from scenepolicy import gated_state as G
from scenepolicy.actions import ACTIONS, N_ACTIONS
from scenepolicy.errors import UserError
from scenepolicy.labelling import LabellingRule
from scenepolicy.preprocess import InputSpec

FORMAT_VERSION = 2
MANIFEST = "manifest.json"
PROVENANCE = "provenance.json"
NOTICE = "NOTICE"
SCHEMA_PATH = "docs/bundle-manifest.schema.json"  # relative to the repository root
POLICY_KINDS = ("shared_backbone", "two_input", "gated")
REQUIRED_GRAPHS = {
    "shared_backbone": ("backbone", "classifier_head", "policy_head"),
    "two_input": ("backbone", "classifier_head", "policy"),
    "gated": ("backbone", "classifier_head", "gate_backbone", "gate_head", "lookaround_head"),
}
POLICY_ROLE = {"shared_backbone": "policy_head", "two_input": "policy", "gated": "lookaround_head"}

# role -> (required inputs, optional inputs, outputs): the fixed tensor names above.
ROLE_TENSORS = {
    "backbone": (("image",), (), ("features",)),
    "policy_backbone": (("image",), (), ("features",)),
    "classifier_head": (("features",), (), ("probs",)),
    "policy_head": (("f_prev", "f_cur"), ("prev_probs",), ("q",)),
    "policy": (("image_prev", "image_cur"), ("prev_probs",), ("q",)),
    "gate_backbone": (("image",), (), ("features",)),
    "gate_head": (("features",), (), ("probs",)),
    "lookaround_head": (("state",), (), ("q",)),
    "lookaround_head_label_free": (("state",), (), ("q",)),
}
Role = Literal["backbone", "policy_backbone", "classifier_head", "policy_head", "policy", "gate_backbone", "gate_head",
               "lookaround_head", "lookaround_head_label_free"]
# a label the manifest carries: a name a robot, a file name and a ROS message can all hold; "unknown" is
# the service's answer below a confidence threshold, so no class may be called that
LABEL_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
LABEL_RULE = "1-64 characters of A-Z, a-z, 0-9, '_', '.' and '-', starting with a letter or digit"
UNKNOWN_LABEL = "unknown"
Precision = Literal["fp32", "int8", "fp16"]
# Semantic Versioning 2.0.0: MAJOR.MINOR.PATCH[-pre-release][+build]
FILE_NAME, SHA256, NAME = r"^[^/\\]+$", r"^[0-9a-f]{64}$", r"^\S+$"
SEMVER = r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)(-[0-9A-Za-z-]+(\.[0-9A-Za-z-]+)*)?(\+[0-9A-Za-z-]+(\.[0-9A-Za-z-]+)*)?$"


class BundleError(UserError, ValueError):
    """A bundle folder that cannot be served; the message says what is wrong and where."""


def check_version(version: str, what: str = "--version") -> str:
    """``version`` if it is a Semantic Versioning version, else a UserError saying so."""
    if not re.match(SEMVER, str(version)):
        raise UserError(f"{what} {version!r}: not a Semantic Versioning version (MAJOR.MINOR.PATCH, e.g. 1.2.0)")
    return str(version)


def short_repr(value: Any, limit: int = 60) -> str:
    r = repr(value)
    return r if len(r) <= limit else r[: limit - 3] + "..."


class _Part(BaseModel):
    # strict: a manifest says 260, not "260" or 260.0; validated from the JSON text (parse_manifest)
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class Preprocessing(_Part):
    """How a frame becomes a graph's image input (``scenepolicy.preprocess``): RGB on 0-255, the
    shorter side resized to the target, centre-cropped to ``height`` x ``width``, then
    ``(pixel - mean) / std`` per channel, laid out NCHW as float32."""

    height: int = Field(gt=0, description="input height in pixels")
    width: int = Field(gt=0, description="input width in pixels")
    mean: tuple[float, float, float] = Field(description="per-channel mean (R, G, B) subtracted from 0-255 values")
    std: tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]] = Field(
        description="per-channel divisor (R, G, B) after the mean")
    color_order: Literal["RGB"]
    layout: Literal["NCHW"]
    resize: Literal["shorter_side_center_crop"]
    value_range: Literal["0-255"]

    def spec(self) -> InputSpec:
        return InputSpec.from_dict(self.model_dump())


Dim = Union[Annotated[int, Field(ge=1)], Annotated[str, Field(min_length=1)]]


class Tensor(_Part):
    """One input or output of a graph, as the ONNX file declares it."""

    dtype: Literal["float32", "float16", "float64", "int64", "int32", "uint8", "bool"]
    shape: list[Dim] = Field(min_length=1, description="sizes; a name (e.g. N, the batch) for a free dimension")

    def dim(self, i: int) -> int | None:
        d = self.shape[i] if -len(self.shape) <= i < len(self.shape) else None
        return d if isinstance(d, int) else None


class Graph(_Part):
    """An ONNX graph file of the bundle."""

    file: str = Field(json_schema_extra={"pattern": FILE_NAME}, description="plain file name inside the bundle folder")
    sha256: str = Field(json_schema_extra={"pattern": SHA256}, description="SHA-256 of the file, checked when the bundle loads")
    precision: Precision
    opset: int = Field(gt=0, description="ONNX opset of the default domain")
    inputs: dict[str, Tensor] = Field(description="input tensors by name, in the graph's order")
    outputs: dict[str, Tensor] = Field(description="output tensors by name, in the graph's order")

    @field_validator("file")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        if v in (".", "..") or not re.match(FILE_NAME, v):
            raise ValueError(f"{v!r} must be a plain file name inside the bundle folder")
        return v

    @field_validator("sha256")
    @classmethod
    def _hex(cls, v: str) -> str:
        if not re.match(SHA256, v):
            raise ValueError(f"{short_repr(v)} is not a SHA-256 (64 lower-case hex digits)")
        return v


class Labelling(_Part):
    """How a node's label follows from the previous node and the classifier (``scenepolicy.labelling``)."""

    kind: Literal["overwrite", "bayes"]
    stay_prob: float = Field(ge=0.0, le=1.0, description="bayes: probability that the next node is in the same room")

    def rule(self) -> LabellingRule:
        return LabellingRule(self.kind, self.stay_prob)


class Gate(_Part):
    """The gate (policy kind ``gated``): a small classifier run on every frame."""

    input: Preprocessing


class SharedBackbonePolicy(_Part):
    """``policy_head`` on the features of the previous and the current image (and the previous probabilities)."""

    kind: Literal["shared_backbone"]


class TwoInputPolicy(_Part):
    """``policy`` on the previous and the current image (and the previous probabilities)."""

    kind: Literal["two_input"]


class Price(_Part):
    run: float = Field(ge=0.0, description="reward given up per classifier run")
    turn: float = Field(ge=0.0, description="reward given up per 30 degrees turned")


class LabelFreePolicy(_Part):
    """``lookaround_head_label_free``: a look-around policy whose state has no part per label
    (``scenepolicy.gated_state.LABEL_FREE_PARTS``), kept beside a label-aware one so that
    ``scenepolicy retarget`` can serve it with any label set."""

    name: Literal["label_free"] = "label_free"
    state_dim: int = Field(gt=0, description="length of the state vector")
    state_layout: list[tuple[str, Annotated[int, Field(gt=0)]]] = Field(
        description="the state's parts in order: [name, width]")
    default_price: Price = Field(description="the price a robot gets unless it sends its own")


class GatedPolicy(_Part):
    """``lookaround_head`` on the state that ``scenepolicy.gated_state`` builds."""

    kind: Literal["gated"]
    name: Literal["label_aware", "label_free"] | None = Field(
        default=None, description="label_free: no state part depends on the labels (any label set); label_aware: "
                                  "one value per label (absent: read from the layout)")
    state_dim: int = Field(gt=0, description="length of the state vector")
    state_layout: list[tuple[str, Annotated[int, Field(gt=0)]]] = Field(
        description="the state's parts in order: [name, width]")
    max_views: int = Field(gt=0, description="most classifier views per node")
    default_price: Price = Field(description="the price a robot gets unless it sends its own")
    label_free: LabelFreePolicy | None = Field(
        default=None, description="a label-free policy beside this one (graph lookaround_head_label_free)")


Policy = Annotated[Union[SharedBackbonePolicy, TwoInputPolicy, GatedPolicy], Field(discriminator="kind")]


class Manifest(_Part):
    """manifest.json: what the service needs to serve the bundle's graphs, and nothing else."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, title="scenepolicy bundle manifest",
                              json_schema_extra={"$comment": "generated from scenepolicy.bundle.Manifest: "
                                                             "scenepolicy bundle schema"})

    format_version: Literal[2] = Field(description="layout of this file; this build reads 2")
    name: str = Field(json_schema_extra={"pattern": NAME}, description="the bundle's name (no spaces)")
    version: str = Field(json_schema_extra={"pattern": SEMVER},
                         description="the bundle's version (Semantic Versioning), given to the export command")
    labels: list[str] = Field(min_length=2, description="scene labels, in the order of every probs output")
    actions: list[str] = Field(json_schema_extra={"const": list(ACTIONS)}, description="action order of every q output")
    input: Preprocessing = Field(description="the classifier's image input (backbone, policy_backbone, policy)")
    gate: Gate | None = Field(default=None, description="policy kind gated only")
    policy: Policy
    labelling: Labelling
    precision: Precision = Field(description="fp32 when every graph is; else the reduced precision some graphs use")
    providers: list[str] | None = Field(default=None, description="ONNX Runtime execution providers to prefer, in order "
                                                                  "(default: TensorRT, CUDA, CPU as available)")
    graphs: dict[Role, Graph]

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not re.match(NAME, v):
            raise ValueError(f"{short_repr(v)} must be a non-empty name without spaces")
        return v

    @field_validator("version")
    @classmethod
    def _semver(cls, v: str) -> str:
        if not re.match(SEMVER, v):
            raise ValueError(f"{short_repr(v)} is not a Semantic Versioning version (MAJOR.MINOR.PATCH, e.g. 2.1.0): "
                             "give one with the export command's --version")
        return v

    @field_validator("labels")
    @classmethod
    def _unique_labels(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v) or not all(v):
            raise ValueError("must be unique, non-empty names")
        bad = [x for x in v if not re.match(LABEL_PATTERN, x) or x == UNKNOWN_LABEL]
        if bad:
            raise ValueError(f"{short_repr(bad[0])}: a label must be {LABEL_RULE}, and not {UNKNOWN_LABEL!r} "
                             "(the service's answer below a threshold)")
        return v

    @field_validator("actions")
    @classmethod
    def _actions(cls, v: list[str]) -> list[str]:
        if tuple(v) != ACTIONS:
            raise ValueError(f"must be {list(ACTIONS)} (this build's order)")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> "Manifest":
        kind = self.policy.kind
        for role in REQUIRED_GRAPHS[kind]:
            if role not in self.graphs:
                raise ValueError(f"graphs: graph {role!r} required for policy kind {kind!r}")
        if (kind == "gated") != (self.gate is not None):
            raise ValueError("gate: required for policy kind 'gated'" if kind == "gated" else
                             f"gate: only a gated bundle has a gate (policy kind {kind!r})")
        for role, g in self.graphs.items():
            need, optional, outs = ROLE_TENSORS[role]
            ins = list(g.inputs)
            if not (set(need) <= set(ins) <= set(need) | set(optional) and set(outs) <= set(g.outputs)):
                extra = f" (+ optional {', '.join(optional)})" if optional else ""
                raise ValueError(f"graphs.{role}: declares inputs {ins} and outputs {list(g.outputs)}; "
                                 f"expected inputs {list(need)}{extra} and outputs {list(outs)}")
        if isinstance(self.policy, GatedPolicy):
            p = self.policy
            layout = [tuple(x) for x in G.state_layout(len(self.labels))]
            if sum(w for _, w in p.state_layout) != p.state_dim:
                raise ValueError(f"policy.state_dim: {p.state_dim} but the state_layout's widths add up to "
                                 f"{sum(w for _, w in p.state_layout)}")
            if G.known_layout(p.state_layout, len(self.labels)) is None or p.max_views != G.MAX_VIEWS:
                raise ValueError(f"policy.state_layout: this build's state (scenepolicy.gated_state, at most "
                                 f"{G.MAX_VIEWS} views) is {[list(x) for x in layout]} (or that without run_similarity); "
                                 "the bundle's policy was trained on another: retrain it or serve it with the build that made it")
            free = G.label_free([name for name, _ in p.state_layout])
            if p.name is not None and (p.name == "label_free") != free:
                raise ValueError(f"policy.name: {p.name!r} but the state layout is label-{'free' if free else 'aware'}")
            alt = p.label_free
            if (alt is not None) != ("lookaround_head_label_free" in self.graphs):
                raise ValueError("policy.label_free and graphs.lookaround_head_label_free: give both or neither")
            if alt is not None:
                if sum(w for _, w in alt.state_layout) != alt.state_dim:
                    raise ValueError(f"policy.label_free.state_dim: {alt.state_dim} but its layout's widths add up to "
                                     f"{sum(w for _, w in alt.state_layout)}")
                names = G.known_layout(alt.state_layout, len(self.labels))
                if names is None or not G.label_free(names):
                    raise ValueError(f"policy.label_free.state_layout: not a label-free layout this build assembles "
                                     f"({[list(x) for x in G.state_layout(len(self.labels), G.LABEL_FREE_PARTS)]})")
        elif "lookaround_head_label_free" in self.graphs:
            raise ValueError("graphs.lookaround_head_label_free: only a gated bundle has one")
        self._check_shapes()
        precisions = {g.precision for g in self.graphs.values()}
        if (self.precision == "fp32") != (precisions == {"fp32"}) or self.precision not in precisions:
            raise ValueError(f"precision: {self.precision!r} but the graphs are {sorted(precisions)}")
        return self

    def _check_shapes(self) -> None:
        """Sizes the graphs share must agree: image inputs with the preprocessing, features between
        backbone and heads, probs with the labels, q with the actions, the state with state_dim."""
        g = self.graphs
        want: list[tuple[str, str, int, int | None, str]] = []  # (role, tensor, axis, expected, what)

        def expect(role: str, tensor: str, axis: int, value: int | None, what: str) -> None:
            if role in g and value is not None and tensor in {**g[role].inputs, **g[role].outputs}:
                want.append((role, tensor, axis, value, what))

        def size(role: str, tensor: str, axis: int) -> int | None:
            if role not in g:
                return None
            t = {**g[role].inputs, **g[role].outputs}.get(tensor)
            return t.dim(axis) if t is not None else None

        n_labels = len(self.labels)
        for role in ("backbone", "policy_backbone", "policy"):
            for image in ("image", "image_prev", "image_cur"):
                expect(role, image, 1, 3, "3 colour channels")
                expect(role, image, 2, self.input.height, "input.height")
                expect(role, image, 3, self.input.width, "input.width")
        if self.gate is not None:
            expect("gate_backbone", "image", 1, 3, "3 colour channels")
            expect("gate_backbone", "image", 2, self.gate.input.height, "gate.input.height")
            expect("gate_backbone", "image", 3, self.gate.input.width, "gate.input.width")
            expect("gate_head", "features", 1, size("gate_backbone", "features", 1), "gate_backbone's features")
            expect("lookaround_head", "state", 1, self.policy.state_dim, "policy.state_dim")  # type: ignore[union-attr]
            alt = getattr(self.policy, "label_free", None)
            if alt is not None:
                expect("lookaround_head_label_free", "state", 1, alt.state_dim, "policy.label_free.state_dim")
        expect("classifier_head", "features", 1, size("backbone", "features", 1), "backbone's features")
        policy_features = size("policy_backbone" if "policy_backbone" in g else "backbone", "features", 1)
        for t in ("f_prev", "f_cur"):
            expect("policy_head", t, 1, policy_features, "the policy's backbone features")
        for role, t in (("classifier_head", "probs"), ("gate_head", "probs"), ("policy_head", "prev_probs"),
                        ("policy", "prev_probs")):
            expect(role, t, 1, n_labels, "the number of labels")
        for role in ("policy_head", "policy", "lookaround_head", "lookaround_head_label_free"):
            expect(role, "q", 1, N_ACTIONS, "the number of actions")
        for role, tensor, axis, value, what in want:
            t = {**g[role].inputs, **g[role].outputs}[tensor]
            got = t.shape[axis] if -len(t.shape) <= axis < len(t.shape) else None
            if got is None:
                raise ValueError(f"graphs.{role}: tensor {tensor!r} has shape {t.shape}; expected a size at axis {axis}")
            if isinstance(got, int) and got != value:
                raise ValueError(f"graphs.{role}: tensor {tensor!r} has shape {t.shape}; axis {axis} should be "
                                 f"{value} ({what})")


def manifest_json_schema() -> dict:
    """The JSON Schema of manifest.json (committed as docs/bundle-manifest.schema.json)."""
    schema = Manifest.model_json_schema()
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}
