"""The model bundle: a versioned folder of ONNX graphs and the ``manifest.json`` that says what
they expect. Written by ``export/``, read (and verified) by ``service/`` and the evaluation.

A bundle folder holds three kinds of file:

- ``manifest.json``: the serving contract, everything the service needs and nothing else: the
  graphs (file, sha256, precision, opset, each tensor's name, dtype and shape), the preprocessing
  of the classifier's (and the gate's) input, the labels and action order, the labelling rule,
  the policy kind (and, for a gated policy, its state layout and default price) and the bundle's
  name and version. ``Manifest`` (``schema.py``) is that contract, stated once: ``load_bundle`` validates
  a manifest with it, and ``docs/bundle-manifest.schema.json`` is its JSON Schema
  (``scenepolicy bundle schema`` prints it).
- ``provenance.json``: how the bundle was made (commands, commits, checkpoints and data,
  parity and int8 figures, training configs); written by ``scenepolicy.export.provenance``,
  never needed to serve (``Bundle.read_provenance`` reads it for people and reports).
- ``NOTICE``: what the weights are and under which terms, generated from the two.

Graph roles and their fixed tensor names:

- ``backbone``:        ``image`` (N,3,H,W) -> ``features`` (N,D)
- ``classifier_head``: ``features`` (N,D) -> ``probs`` (N,C)    (softmax over ``labels``)
- ``policy_head``:     ``f_prev``, ``f_cur`` (N,D) [, ``prev_probs`` (N,C)] -> ``q`` (N,6)
  (policy kind ``shared_backbone``: features of the previous image are cached)
- ``policy``:          ``image_prev``, ``image_cur`` (N,3,H,W) [, ``prev_probs``] -> ``q`` (N,6)
  (policy kind ``two_input``: the paper's two-ResNet-18 network)
- ``gate_backbone``:   ``image`` (N,3,h,w) at the manifest's ``gate.input`` -> ``features`` (N,G)
- ``gate_head``:       ``features`` (N,G) -> ``probs`` (N,C)
- ``lookaround_head``: ``state`` (N,S) -> ``q`` (N,6)
  (policy kind ``gated``: the gate runs on every frame, the classifier only on the views the
  policy asks for; ``scenepolicy.gated_state`` defines the state, ``policy.state_layout`` lists
  its parts and ``policy.default_price`` the price of a classifier run and of a 30-degree turn)

The classifier is always ``backbone`` + ``classifier_head``. A shared-backbone policy uses the
``backbone`` features unless the bundle has an optional ``policy_backbone`` graph (same tensor
names as ``backbone``), used when the policy fine-tuned a backbone of its own.
The package is three modules: ``schema`` (the contract: roles, tensor names, ``Manifest``),
``loader`` (``load_bundle``, ``Bundle``) and ``writer`` (``write_manifest``); their public names
are importable from here. ``scenepolicy bundle schema | check DIR`` is its command
(``scenepolicy/bundle/cli.py``).
"""

from scenepolicy.bundle.loader import Bundle, explain, load_bundle, parse_manifest, read_manifest, sha256_file
from scenepolicy.bundle.schema import (
    FORMAT_VERSION,
    MANIFEST,
    NOTICE,
    POLICY_KINDS,
    POLICY_ROLE,
    PROVENANCE,
    REQUIRED_GRAPHS,
    ROLE_TENSORS,
    SCHEMA_PATH,
    BundleError,
    Gate,
    GatedPolicy,
    Graph,
    Labelling,
    Manifest,
    Preprocessing,
    Price,
    SharedBackbonePolicy,
    Tensor,
    TwoInputPolicy,
    check_version,
    manifest_json_schema,
)
from scenepolicy.bundle.writer import json_text, manifest_text, write_manifest

__all__ = [
    "FORMAT_VERSION", "MANIFEST", "NOTICE", "POLICY_KINDS", "POLICY_ROLE", "PROVENANCE", "REQUIRED_GRAPHS", "ROLE_TENSORS",
    "SCHEMA_PATH", "Bundle", "BundleError", "Gate", "GatedPolicy", "Graph", "Labelling", "Manifest", "Preprocessing", "Price",
    "SharedBackbonePolicy", "Tensor", "TwoInputPolicy", "check_version", "explain", "json_text", "load_bundle",
    "manifest_json_schema", "manifest_text", "parse_manifest", "read_manifest", "sha256_file", "write_manifest",
]
