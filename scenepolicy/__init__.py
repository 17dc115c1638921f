"""scenepolicy: label topological-map nodes with scene types using few classifier runs.

This package holds the torch-free core shared by training, export and the service:
action names, the bundle manifest, image preprocessing and the node decision/labelling rules.
"""

__version__ = "0.1.0"
