"""Maps the card's folders onto one import namespace, ``mmpc`` (see pyproject.toml)."""
from setuptools import find_packages, setup

ROOTS = {"mmpc": "nodes", "mmpc.msgs": "msgs", "mmpc.tools": "tools"}
package_dir = dict(ROOTS)
for name, folder in ROOTS.items():
    for sub in find_packages(folder):
        package_dir[f"{name}.{sub}"] = f"{folder}/{sub.replace('.', '/')}"

setup(
    packages=sorted(package_dir),
    package_dir=package_dir,
    package_data={"mmpc.msgs": ["msg/*.msg", "README.md"]},
)
