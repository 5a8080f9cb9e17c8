"""Maps the card's folders onto one import namespace, ``mmpc`` (see pyproject.toml).

Code: ``nodes/`` -> ``mmpc``, ``msgs/`` -> ``mmpc.msgs``, ``tools/`` -> ``mmpc.tools``. Data:
``urdf/`` and ``launch_configs/`` ship inside the package (``mmpc/urdf``, ``mmpc/launch_configs``)
so that a non-editable install finds them (``mmpc.paths``); in a checkout they are read in place.
"""
from setuptools import find_packages, setup

ROOTS = {"mmpc": "nodes", "mmpc.msgs": "msgs", "mmpc.tools": "tools"}
DATA = {"mmpc.urdf": ("urdf", ["*.urdf", "*.srdf"]),
        "mmpc.launch_configs": ("launch_configs", ["*.yaml", "*.md"])}
DATA_SUBFOLDERS = {"mmpc.launch_configs": ("goals", "scenarios", "multihost")}

package_dir = dict(ROOTS)
for name, folder in ROOTS.items():
    for sub in find_packages(folder):
        package_dir[f"{name}.{sub}"] = f"{folder}/{sub.replace('.', '/')}"
package_data = {"mmpc.msgs": ["msg/*.msg", "README.md"]}
for name, (folder, patterns) in DATA.items():
    for sub in ("", *DATA_SUBFOLDERS.get(name, ())):
        pkg = f"{name}.{sub}" if sub else name
        package_dir[pkg] = f"{folder}/{sub}" if sub else folder
        package_data[pkg] = patterns

setup(
    packages=sorted(package_dir),
    package_dir=package_dir,
    package_data=package_data,
)
