"""Packaging of the one `scenepolicy` namespace.

The top-level folders show the flow of the project (sim -> training -> export -> service <- clients)
and are the homes of the namespace's parts: `sim/` is `scenepolicy.sim`, `training/` is
`scenepolicy.training`, and so on (docs/ARCHITECTURE.md). Metadata lives in pyproject.toml; this
file only maps folders to packages, and maps just the folders present, so the service image, which
copies `scenepolicy/` and `service/` alone, installs a torch-free `scenepolicy.service`.
"""

from pathlib import Path

from setuptools import setup

HERE = Path(__file__).parent
PARTS = {"sim": "sim", "training": "training", "export": "export", "service": "service", "clients": "clients"}

package_dir = {"scenepolicy": "scenepolicy"}
packages = ["scenepolicy", "scenepolicy.bundle", "scenepolicy.data"]
for part, folder in PARTS.items():
    if not (HERE / folder / "__init__.py").is_file():
        continue
    package_dir[f"scenepolicy.{part}"] = folder
    for init in sorted((HERE / folder).rglob("__init__.py")):
        sub = init.parent.relative_to(HERE / folder)
        if sub.parts and sub.parts[0] in ("python", "ros2"):  # separate distributions under clients/
            continue
        packages.append(".".join(("scenepolicy", part, *sub.parts)))

setup(
    packages=packages,
    package_dir=package_dir,
    package_data={"scenepolicy.service": ["static/*"], "scenepolicy.data": ["places5_manifest.csv", "places5_README.md"]},
)
