"""msgs/ as a ROS 2 package (mmpc_msgs): package.xml and CMakeLists.txt agree with msg/*.msg.

No ROS 2 here, so nothing is built: the checks are what colcon / rosidl would need of these
files' text (well-formed package format 3, every .msg file listed once in
``rosidl_generate_interfaces``, every package a .msg file uses declared in both files).
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET

from mmpc.msgs import codec

PKG = codec.MSG_DIR.parent


def _used_packages() -> set[str]:
    used = set()
    for path in codec.MSG_DIR.glob("*.msg"):
        for line in path.read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if line and "/" in line.split()[0]:
                used.add(line.split()[0].split("/")[0])
    return used


def test_package_xml_is_a_format_3_interface_package():
    root = ET.parse(PKG / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == codec.PACKAGE == "mmpc_msgs"
    assert root.findtext("version") and root.findtext("description") and root.findtext("license")
    assert root.find("maintainer").get("email")
    assert {e.text for e in root.findall("buildtool_depend")} == {"ament_cmake", "rosidl_default_generators"}
    assert {e.text for e in root.findall("exec_depend")} == {"rosidl_default_runtime"}
    assert root.findtext("member_of_group") == "rosidl_interface_packages"
    assert root.find("export").findtext("build_type") == "ament_cmake"
    assert {e.text for e in root.findall("depend")} == _used_packages()


def test_cmakelists_generates_every_msg_file():
    text = (PKG / "CMakeLists.txt").read_text()
    assert re.search(r"^project\(mmpc_msgs\)$", text, re.M)
    (block,) = re.findall(r"rosidl_generate_interfaces\(\$\{PROJECT_NAME\}(.*?)\)", text, re.S)
    listed = re.findall(r'"(msg/[A-Za-z0-9_]+\.msg)"', block)
    assert sorted(listed) == sorted(f"msg/{p.name}" for p in codec.MSG_DIR.glob("*.msg"))
    assert len(listed) == len(set(listed))
    deps = re.search(r"DEPENDENCIES([^\n]*)", block).group(1).split()
    assert set(deps) == _used_packages()
    for pkg in ("ament_cmake", "rosidl_default_generators", *deps):
        assert f"find_package({pkg} REQUIRED)" in text
    assert text.count("(") == text.count(")") and text.rstrip().endswith("ament_package()")
    for path in codec.MSG_DIR.glob("*.msg"):  # rosidl: type names are CamelCase file stems
        assert re.fullmatch(r"[A-Z][A-Za-z0-9]*", path.stem)
