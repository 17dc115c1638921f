"""Simulated homes in the Active Vision Dataset layout, rendered on the CPU.

Modules, in the order a home is made:

- ``plan``: rooms (binary space partition of a footprint), doorways, one wall face per room side;
- ``materials`` / ``textures``: per-home wall, floor and ceiling finishes; procedural tiles;
- furniture: ``primitives`` (boxes and upright cylinders grouped into objects), ``placement``
  (a room's free floor, kept clear of doorways), ``object_textures`` (per-home object materials,
  the texture recipes of object types), ``furniture`` (the builders, one per object type or set)
  and ``furnishing`` (which builders furnish which room type, once; ``furnish`` one room);
- ``home``: one home end to end (photo panels, scan points, forward/backward/left/right links);
- ``scene`` / ``render``: the compiled arrays and the numpy column ray caster;
- ``avd_writer``: jpg_rgb/, annotations.json, image_structs.mat, scene_labels.json, cameras.txt,
  home.json (docs/FORMATS.md);
- ``generate``: rendering on a process pool, the default train/val/test split;
- ``contact_sheet`` and ``cli``: ``scenepolicy sim generate | contact-sheet | paths``; ``paths_cli``: the
  statistics, charts and picture of ``sim paths`` (the paths themselves are ``scenepolicy.data.paths``).
"""
