"""Trained models -> verified ONNX bundles: ``scenepolicy export`` (see export/README.md)."""
