"""Simulated homes in the Active Vision Dataset layout, rendered on the CPU.

Modules, in the order a home is made:

- ``plan``: rooms (binary space partition of a footprint), doorways, one wall face per room side;
- ``materials`` / ``textures``: per-home wall, floor and ceiling finishes; procedural tiles;
- ``furniture``: per-scene-type objects made of boxes and upright cylinders, placed at random;
- ``home``: one home end to end (photo panels, scan points, forward/backward/left/right links);
- ``scene`` / ``render``: the compiled arrays and the numpy column ray caster;
- ``avd_writer``: jpg_rgb/, annotations.json, image_structs.mat, scene_labels.json, cameras.txt,
  home.json (docs/FORMATS.md);
- ``generate``: rendering on a process pool, the default train/val/test split;
- ``contact_sheet`` and ``cli``: ``scenepolicy sim generate | contact-sheet | paths``.
"""
