"""The TIAGo++ URDF from `example-robot-data`, mended and reduced for this task.

Both MuJoCo (`assets.robot`) and Pinocchio (`pipeline.kinematics`) load the string this
module makes, so they share one kinematic tree. MuJoCo's URDF import reads no COLLADA meshes
and refuses inertias that are not positive definite, hence the mends:

- fixed mobile base: wheels, casters and suspension removed;
- the Hey5 hands removed and replaced by a parallel-jaw gripper (two prismatic fingers) and a
  `gripper_<side>_grasping_frame` link at the arm's tool frame;
- `package://` paths made absolute; `.dae` collision meshes (MuJoCo reads STL/OBJ) converted
  to STL with the `assimp` tool that ships in cmeel-assimp (a Pinocchio dependency), cached
  under `$XDG_CACHE_HOME/bottlefarm/meshes`; where the tool is missing they are dropped (the
  MJX scenes load no robot meshes); `.dae` visuals (the camera housing) are dropped;
- inertias that are not positive definite (antennas and a few other links) made diagonal and
  positive; Gazebo and transmission tags dropped.
"""

from __future__ import annotations

import functools
import os
import pathlib
import site
import subprocess
import sys
import xml.etree.ElementTree as ET

from bottlefarm.assets import constants as C

_ROBOT_SUBDIR = "example-robot-data/robots/tiago_description"
_DROP_PREFIXES = ("hand_", "wheel_", "caster_", "suspension_")


def share_dir() -> pathlib.Path:
    """The `cmeel.prefix/share` directory of example-robot-data (Pinocchio's package dir).

    `BOTTLEFARM_ROBOT_DATA` may name a directory laid out like that share dir, e.g. one that
    holds only the URDF on a machine that trains in MJX (whose scenes load no meshes).
    """
    override = os.environ.get("BOTTLEFARM_ROBOT_DATA")
    if override:
        if not (pathlib.Path(override) / _ROBOT_SUBDIR).is_dir():
            raise FileNotFoundError(f"BOTTLEFARM_ROBOT_DATA={override!r} has no {_ROBOT_SUBDIR}/")
        return pathlib.Path(override)
    for base in site.getsitepackages() + [site.getusersitepackages()] + sys.path:
        cand = pathlib.Path(base) / "cmeel.prefix" / "share"
        if (cand / _ROBOT_SUBDIR).is_dir():
            return cand
    raise FileNotFoundError(
        "example-robot-data's TIAGo description was not found under any site-packages "
        f"'cmeel.prefix/share/{_ROBOT_SUBDIR}'. Install it with `pip install 'example-robot-data>=6,<7'`."
    )


def original_urdf_path() -> pathlib.Path:
    return share_dir() / _ROBOT_SUBDIR / "robots" / "tiago_dual.urdf"


def _mesh_cache() -> pathlib.Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(pathlib.Path.home() / ".cache")
    return pathlib.Path(base) / "bottlefarm" / "meshes"


@functools.cache
def dae_to_stl(dae: str) -> str | None:
    """STL copy of a COLLADA mesh (same frame and units), or None if assimp is unavailable."""
    src = pathlib.Path(dae)
    out = _mesh_cache() / f"{src.parent.name}_{src.stem}.stl"
    if out.is_file() and out.stat().st_mtime >= src.stat().st_mtime:
        return str(out)
    prefix = share_dir().parent
    tool = prefix / "bin" / "assimp"
    if not tool.is_file():
        return None
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".{os.getpid()}.tmp.stl")
    env = {**os.environ, "LD_LIBRARY_PATH": f"{prefix / 'lib'}:{os.environ.get('LD_LIBRARY_PATH', '')}"}
    done = subprocess.run([str(tool), "export", str(src), str(tmp), "-fstlb"], env=env, capture_output=True)
    if done.returncode != 0 or not tmp.is_file():
        return None
    tmp.replace(out)
    return str(out)


def _dropped(name: str) -> bool:
    return name.startswith(_DROP_PREFIXES)


def _fix_inertia(inertial: ET.Element) -> None:
    inertia = inertial.find("inertia")
    if inertia is None:
        return
    diag = [abs(float(inertia.get(k, "0"))) for k in ("ixx", "iyy", "izz")]
    off = [float(inertia.get(k, "0")) for k in ("ixy", "ixz", "iyz")]
    d = sorted(diag)
    if min(diag) > 0 and d[0] + d[1] >= d[2] and all(abs(o) < 1e-3 * max(diag) for o in off):
        return
    # Not (safely) positive definite: keep a diagonal inertia that satisfies the triangle
    # inequality, bounded below so tiny links do not make the model stiff.
    m = max(d[2], 1e-5)
    for k in ("ixx", "iyy", "izz"):
        inertia.set(k, repr(max(float(inertia.get(k, "0")), m)))
    for k in ("ixy", "ixz", "iyz"):
        inertia.set(k, "0")


def _gripper_xml(side: str) -> list[ET.Element]:
    """Links and joints of a PAL-like parallel gripper attached at the tool frame.

    The tool frame's x axis points out of the wrist; fingers slide along its y axis.
    """
    p = f"gripper_{side}"
    L, F, T = C.PALM_LENGTH_M, C.FINGER_LENGTH_M, C.FINGER_TRAVEL_M
    out = [
        ET.fromstring(
            f'<link name="{p}_link"><inertial><origin xyz="{L / 2} 0 0"/><mass value="0.5"/>'
            f'<inertia ixx="4e-4" iyy="4e-4" izz="4e-4" ixy="0" ixz="0" iyz="0"/></inertial>'
            f'<visual><origin xyz="{L / 2} 0 0"/><geometry><box size="{L} 0.1 0.05"/></geometry></visual>'
            f'<collision><origin xyz="{L / 2} 0 0"/><geometry><box size="{L} 0.1 0.05"/></geometry></collision>'
            f"</link>"
        ),
        ET.fromstring(
            f'<joint name="{p}_joint" type="fixed"><parent link="{C.TOOL_LINK[side]}"/>'
            f'<child link="{p}_link"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>'
        ),
        ET.fromstring(f'<link name="{C.GRASP_FRAME[side]}"/>'),
        ET.fromstring(
            f'<joint name="{p}_grasping_fixed_joint" type="fixed"><parent link="{p}_link"/>'
            f'<child link="{C.GRASP_FRAME[side]}"/><origin xyz="{C.GRASP_OFFSET_M} 0 0" rpy="0 0 0"/></joint>'
        ),
    ]
    for finger, sign in (("left", 1.0), ("right", -1.0)):
        # Finger joint q in [0, T] closes the finger toward the centre line.
        out.append(
            ET.fromstring(
                f'<link name="{p}_{finger}_finger_link"><inertial><origin xyz="{F / 2} 0 0"/>'
                f'<mass value="0.05"/><inertia ixx="2e-5" iyy="2e-5" izz="2e-5" ixy="0" ixz="0" iyz="0"/></inertial>'
                f'<visual><origin xyz="{F / 2} 0 0"/><geometry><box size="{F} 0.01 0.03"/></geometry></visual>'
                f'<collision><origin xyz="{F / 2} 0 0"/><geometry><box size="{F} 0.01 0.03"/></geometry></collision>'
                f"</link>"
            )
        )
        out.append(
            ET.fromstring(
                f'<joint name="{p}_{finger}_finger_joint" type="prismatic"><parent link="{p}_link"/>'
                f'<child link="{p}_{finger}_finger_link"/>'
                f'<origin xyz="{L} {sign * (T + 0.005)} 0" rpy="0 0 0"/><axis xyz="0 {-sign} 0"/>'
                f'<limit lower="0" upper="{T}" effort="50" velocity="0.1"/></joint>'
            )
        )
    return out


@functools.cache
def tiago_urdf_string(with_mujoco_tag: bool = True, convert_dae: bool = True) -> str:
    """The mended, reduced TIAGo++ URDF as a string.

    `convert_dae=False` drops the COLLADA collision meshes instead of converting them (for
    the MJX scenes, which keep no robot meshes).
    With `with_mujoco_tag`, a `<mujoco><compiler .../></mujoco>` block keeps every URDF link
    as a MuJoCo body (`fusestatic="false"`), so tool, F/T and camera frames survive, and sets
    `balanceinertia="true"`, without which an MJCF saved from the model does not reload.
    """
    path = original_urdf_path()
    root = ET.parse(path).getroot()
    share = share_dir()

    for tag in ("gazebo", "transmission"):
        for el in root.findall(tag):
            root.remove(el)
    for link in root.findall("link"):
        if _dropped(link.get("name", "")):
            root.remove(link)
    for joint in root.findall("joint"):
        if _dropped(joint.get("name", "")) or _dropped(joint.find("child").get("link")):
            root.remove(joint)

    for link in root.findall("link"):
        for vis in link.findall("visual"):
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                continue
            fn = mesh.get("filename").replace("package://", f"{share}/")
            if fn.endswith(".dae"):
                link.remove(vis)  # MuJoCo reads no COLLADA; the camera housing is cosmetic.
                continue
            mesh.set("filename", fn)
        for col in link.findall("collision"):
            mesh = col.find("geometry/mesh")
            if mesh is None:
                continue
            fn = mesh.get("filename").replace("package://", f"{share}/")
            if fn.endswith(".dae"):
                # Not the link's visual STL: its collision origin offsets would misplace it.
                fn = dae_to_stl(fn) if convert_dae else None
                if fn is None:
                    link.remove(col)
                    continue
            mesh.set("filename", fn)
        inertial = link.find("inertial")
        if inertial is not None:
            _fix_inertia(inertial)

    for side in C.SIDES:
        for el in _gripper_xml(side):
            root.append(el)

    if with_mujoco_tag:
        root.insert(
            0,
            ET.fromstring(
                '<mujoco><compiler fusestatic="false" discardvisual="false" '
                'balanceinertia="true" strippath="false"/></mujoco>'
            ),
        )
    return ET.tostring(root, encoding="unicode")
