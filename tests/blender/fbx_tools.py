"""Reading FBX files with assimp (Debian ``assimp-utils``), independently of Blender.

``assimp info`` gives the counts (bones, animations, channels); ``assimp
dump`` writes the imported scene as XML, from which the node tree, the
skinning bones of every mesh and the channels of every animation (with their
key counts) are read by name.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

ASSIMP = shutil.which("assimp")


def _run(*args: str) -> str:
    if ASSIMP is None:
        raise RuntimeError("assimp is not installed (Debian package assimp-utils)")
    done = subprocess.run([ASSIMP, *args], capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise RuntimeError(f"assimp {' '.join(args)} failed ({done.returncode}): {done.stderr or done.stdout}")
    return done.stdout


def info_counts(path) -> dict[str, int]:
    """The counts of ``assimp info``: {"Nodes": 19, "Bones": 16, "Animations": 1, ...}."""
    counts = {}
    for line in _run("info", str(path)).splitlines():
        match = re.match(r"^([A-Za-z][A-Za-z .()]*?):\s+(\d+)\s*$", line)
        if match:
            counts[match.group(1).strip()] = int(match.group(2))
    return counts


@dataclass
class Channel:
    node: str
    position_keys: int
    rotation_keys: int
    scaling_keys: int


@dataclass
class AssimpScene:
    """What assimp's XML dump of a file holds, by name."""

    nodes: dict[str, str | None] = field(default_factory=dict)  # node name -> parent name
    mesh_bones: list[list[str]] = field(default_factory=list)  # per mesh, its skinning bones
    animations: dict[str, list[Channel]] = field(default_factory=dict)  # name -> channels

    def children(self, parent: str) -> list[str]:
        return [n for n, p in self.nodes.items() if p == parent]

    def descendants(self, root: str) -> list[str]:
        out, todo = [], self.children(root)
        while todo:
            name = todo.pop(0)
            out.append(name)
            todo.extend(self.children(name))
        return out


def dump(path, workdir) -> AssimpScene:
    """Parse ``assimp dump`` (XML) of the file at ``path``; the XML goes to ``workdir``."""
    xml_path = Path(workdir) / (Path(path).stem + ".assimp.xml")
    _run("dump", str(path), str(xml_path))
    root = ET.parse(xml_path).getroot()
    scene = AssimpScene()

    def walk(element, parent):
        for node in element.findall("Node"):
            name = node.get("name")
            scene.nodes[name] = parent
            walk(node.find("NodeList") if node.find("NodeList") is not None else node, name)

    walk(root.find("Scene"), None)
    for mesh in root.iter("Mesh"):
        scene.mesh_bones.append([bone.get("name") for bone in mesh.iter("Bone")])
    for animation in root.iter("Animation"):
        channels = []
        for anim in animation.iter("NodeAnim"):
            def keys(tag):
                element = anim.find(tag)
                return int(element.get("num")) if element is not None else 0
            channels.append(Channel(anim.get("node"), keys("PositionKeyList"),
                                    keys("RotationKeyList"), keys("ScalingKeyList")))
        scene.animations[animation.get("name")] = channels
    return scene
