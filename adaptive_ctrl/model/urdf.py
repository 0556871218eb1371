"""URDF files: read with the line of every element, checked, and written as changed copies.

The XML is parsed by lxml, which keeps the line of each element (``sourceline``), so that an error
names the element and where it stands: ``joint 'j1' (line 42 of 'arm.urdf') has axis xyz="0 0 0"
...``. The checks made here are those that Pinocchio's URDF parser (urdfdom) does not make, or
makes with a message naming neither the element nor the file: the text and the root element,
unique and non-empty names, joints naming links of the file, one tree (no closed loop, one root),
joint types, the axes of moving joints, the leaders of mimic joints and at least one moving joint.
The values urdfdom reads (a mass that is not a number, ...) are left to it;
:mod:`adaptive_ctrl.model.arm` turns its log into the error.

:func:`modify` changes a parsed file in place (link masses scaled with their inertias, a payload
link welded to a link, mesh paths made absolute) and :func:`write_atomic` writes it. Every other
element, attribute and comment of the file is kept as it was.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lxml import etree

from .. import _files
from ..exceptions import RobotLoadError, ShapeError, UnsupportedJointError

__all__: list[str] = []

MOVING_TYPES = frozenset({"revolute", "continuous", "prismatic"})
_URDF_JOINT_TYPES = MOVING_TYPES | {"fixed", "floating", "planar"}
_MULTI_DOF_TYPES = {"floating": "6 DOF", "planar": "3 DOF"}
_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")

Element = Any
"""An lxml element (``lxml.etree._Element``, which has no public type)."""


@dataclass(frozen=True)
class UrdfInfo:
    """What the XML of a URDF says that Pinocchio's model does not keep.

    Attributes:
        mimics: each joint with a ``<mimic>`` tag, and the joint it follows.
        no_inertial: the links without an ``<inertial>`` element.
        link_lines: the line of each ``<link>`` in the file.
        joint_lines: the line of each ``<joint>`` in the file.
    """

    mimics: Mapping[str, str]
    no_inertial: frozenset[str]
    link_lines: Mapping[str, int]
    joint_lines: Mapping[str, int]

    def where(self, kind: str, name: str, path: Path | None) -> str:
        """`` (line L of 'file')`` for a link or joint of the file, or ``""`` when unknown."""
        line = (self.link_lines if kind == "link" else self.joint_lines).get(name)
        if line is None:
            return f" ('{path}')" if path else ""
        return f" (line {line} of '{path}')" if path else f" (line {line})"


def _line(element: Element) -> int:
    """The line of an element in its file (0 when lxml does not know it)."""
    return int(element.sourceline or 0)


def _at(element: Element, path: Path) -> str:
    return f"line {_line(element)} of '{path}'"


def _lines(elements: Sequence[Element]) -> str:
    """``line 3`` or ``lines 3 and 7`` or ``lines 3, 5 and 7``."""
    numbers = [str(_line(e)) for e in elements]
    if len(numbers) == 1:
        return f"line {numbers[0]}"
    return f"lines {', '.join(numbers[:-1])} and {numbers[-1]}"


def parse(path: Path) -> Element:
    """Read a URDF file's text and XML; return its ``<robot>`` element.

    Raises:
        RobotLoadError: the file is missing, unreadable, empty, not UTF-8, not well-formed XML or
            not a ``<robot>``; the message names the file (and the line, where there is one).
    """
    if not path.is_file():
        raise RobotLoadError(f"URDF file '{path}' does not exist (or is not a file).")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise RobotLoadError(f"URDF file '{path}' cannot be read: {err}.") from err
    if not data.strip():
        raise RobotLoadError(f"URDF file '{path}' is empty; a URDF needs a <robot> element.")
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data[: err.start].count(b"\n") + 1
        raise RobotLoadError(
            f"URDF file '{path}' is not UTF-8 text: byte 0x{data[err.start]:02x} at line {line} "
            "cannot be decoded; save the file as UTF-8."
        ) from err
    # No entities, no network: a URDF is plain data.
    parser = etree.XMLParser(resolve_entities=False, no_network=True, huge_tree=False)
    try:
        root = etree.fromstring(data, parser=parser)
    except (etree.XMLSyntaxError, ValueError) as err:
        raise RobotLoadError(f"URDF file '{path}' is not well-formed XML: {err}.") from err
    if root.tag != "robot":
        raise RobotLoadError(
            f"URDF file '{path}' has root element <{root.tag}>; a URDF needs <robot>."
        )
    return root


def _named(elements: Sequence[Element], what: str, path: Path) -> dict[str, Element]:
    """Map name -> element; every element needs a unique, non-empty name."""
    out: dict[str, Element] = {}
    for index, element in enumerate(elements, start=1):
        name = element.get("name", "").strip()
        if not name:
            raise RobotLoadError(
                f"URDF file '{path}': <{what}> number {index} has no name attribute "
                f'({_lines([element])}); every <{what}> needs a unique name="...".'
            )
        if name in out:
            raise RobotLoadError(
                f"URDF file '{path}' has two <{what}> elements named '{name}' "
                f"({_lines([out[name], element])}): {what} names must be unique; rename or "
                "remove one of them."
            )
        out[name] = element
    return out


def _joint_link(joint: Element, role: str, links: Mapping[str, Element], path: Path) -> str:
    """The link named by a joint's <parent> or <child>, which must be a <link> of the file."""
    name = joint.get("name")
    tag = joint.find(role)
    link = (tag.get("link", "") if tag is not None else "").strip()
    if not link:
        raise RobotLoadError(
            f"joint '{name}' ({_at(joint, path)}) has no <{role} link=\"...\"/>: every joint "
            "needs a parent and a child link."
        )
    if link not in links:
        raise RobotLoadError(
            f"joint '{name}' ({_at(tag, path)}) names {role} link '{link}', which is not a "
            f"<link> of the file (links: {sorted(links)}); add the link or fix the name."
        )
    return link


def _check_axis(joint: Element, path: Path) -> None:
    """A moving joint's axis must be three finite numbers, not all zero (default 1 0 0)."""
    axis = joint.find("axis")
    if axis is None:
        return
    text = axis.get("xyz", "1 0 0")
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        values = []
    name = joint.get("name")
    if len(values) != 3 or not all(np.isfinite(values)):
        raise RobotLoadError(
            f"joint '{name}' ({_at(axis, path)}) has axis xyz=\"{text}\": an axis needs three "
            'finite numbers, e.g. xyz="0 0 1".'
        )
    if not any(values):
        raise RobotLoadError(
            f"joint '{name}' ({_at(axis, path)}) has axis xyz=\"{text}\": an axis needs a "
            "non-zero vector (the direction the joint turns about or slides along), e.g. "
            'xyz="0 0 1".'
        )


def _check_tree(
    parent_of: Mapping[str, tuple[str, str]],
    links: Mapping[str, Element],
    joints: Mapping[str, Element],
    path: Path,
) -> None:
    """The links and joints must form one tree: no closed loop, one root link."""
    for link in links:
        seen = [link]
        chain: list[str] = []
        current = link
        while current in parent_of:
            joint, current = parent_of[current]
            chain.append(joint)
            if current == link:
                raise RobotLoadError(
                    f"URDF file '{path}' has a closed kinematic loop: link '{link}' is its own "
                    f"ancestor through joints {chain} (the link at {_lines([links[link]])}, the "
                    f"joints at {_lines([joints[j] for j in chain])}); a URDF must be a tree "
                    "(closed loops are not supported): remove one of these joints."
                )
            if current in seen:
                break  # a loop above this link: reported when its own links are visited
            seen.append(current)
    roots = [link for link in links if link not in parent_of]
    if len(roots) > 1:
        raise RobotLoadError(
            f"URDF file '{path}' has {len(roots)} root links {roots} "
            f"({_lines([links[r] for r in roots])}; links that are the child of no joint): a "
            "URDF must be one tree; connect each extra root to the tree with a joint, or remove "
            "it."
        )


def validate(path: Path) -> tuple[Element, UrdfInfo]:
    """Check the text and the structure of a URDF before Pinocchio parses it.

    Returns:
        The ``<robot>`` element and what the file says that Pinocchio's model does not keep.

    Raises:
        RobotLoadError: the file is missing, empty, not UTF-8, not XML, not a ``<robot>``, or its
            links and joints are not one tree of named elements; the message names the element
            and its line.
        UnsupportedJointError: a joint is floating, planar or of an unknown type.
    """
    root = parse(path)
    links = _named(root.findall("link"), "link", path)
    if not links:
        raise RobotLoadError(f"URDF file '{path}' has no <link>; an arm needs links and joints.")
    joints = _named(root.findall("joint"), "joint", path)
    parent_of: dict[str, tuple[str, str]] = {}
    mimics: dict[str, str] = {}
    for name, joint in joints.items():
        kind = joint.get("type", "")
        if kind not in _URDF_JOINT_TYPES:
            raise UnsupportedJointError(
                f"joint '{name}' ({_at(joint, path)}) has type '{kind}', which is not a URDF "
                f"joint type: use one of {sorted(_URDF_JOINT_TYPES)} (an arm's moving joints "
                "are revolute, continuous or prismatic)."
            )
        if kind in _MULTI_DOF_TYPES:
            raise UnsupportedJointError(
                f"joint '{name}' ({_at(joint, path)}) is a {kind} joint (URDF type '{kind}', "
                f"{_MULTI_DOF_TYPES[kind]}): only 1-DOF joints (revolute, continuous, prismatic) "
                "are supported and an arm must have a fixed base. Make it a fixed joint (to weld "
                "the robot to the world) or remove it."
            )
        parent = _joint_link(joint, "parent", links, path)
        child = _joint_link(joint, "child", links, path)
        if child in parent_of:
            other = parent_of[child][0]
            raise RobotLoadError(
                f"URDF file '{path}' has a closed kinematic loop: link '{child}' is the child of "
                f"two joints, '{other}' and '{name}' (the link at {_lines([links[child]])}, the "
                f"joints at {_lines([joints[other], joint])}); a URDF must be a tree (closed loops "
                "are not supported): remove one of the joints, or give it its own child link."
            )
        parent_of[child] = (name, parent)
        if kind in MOVING_TYPES:
            _check_axis(joint, path)
        mimic = joint.find("mimic")
        if mimic is not None and kind in MOVING_TYPES:
            leader = mimic.get("joint", "").strip()
            if leader not in joints or leader == name:
                raise RobotLoadError(
                    f"joint '{name}' ({_at(mimic, path)}) has <mimic joint=\"{leader}\">, which "
                    f"is not another joint of the file (joints: {sorted(joints)})."
                )
            mimics[name] = leader
    _check_tree(parent_of, links, joints, path)
    if not any(j.get("type") in MOVING_TYPES for j in joints.values()):
        raise RobotLoadError(
            f"URDF file '{path}' has no moving joint (joints: {sorted(joints)}): an arm needs at "
            "least one revolute, continuous or prismatic joint."
        )
    no_inertial = frozenset(n for n, link in links.items() if link.find("inertial") is None)
    return root, UrdfInfo(
        mimics,
        no_inertial,
        {n: _line(e) for n, e in links.items()},
        {n: _line(e) for n, e in joints.items()},
    )


def lenient_info(path: Path) -> UrdfInfo:
    """The mimic joints and element lines of a URDF that Pinocchio already parsed; empty on error.

    For the files of example-robot-data, whose structure is not checked here.
    """
    try:
        root = etree.parse(str(path), etree.XMLParser(resolve_entities=False, no_network=True))
    except (OSError, etree.XMLSyntaxError):
        return UrdfInfo({}, frozenset(), {}, {})
    mimics: dict[str, str] = {}
    joint_lines: dict[str, int] = {}
    link_lines = {str(e.get("name")): _line(e) for e in root.findall("link") if e.get("name")}
    for joint in root.findall("joint"):
        name = joint.get("name")
        if not name:
            continue
        joint_lines[str(name)] = _line(joint)
        mimic = joint.find("mimic")
        if mimic is not None and mimic.get("joint"):
            mimics[str(name)] = str(mimic.get("joint"))
    return UrdfInfo(mimics, frozenset(), link_lines, joint_lines)


# -- changed copies -----------------------------------------------------------------------------
def _fmt(x: float) -> str:
    return repr(float(x))


def _positive(value: Any, what: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = float("nan")
    if not (np.isfinite(x) and x > 0.0):
        raise RobotLoadError(f"{what} must be a positive finite number; got {value!r}.")
    return x


def _scale_link(link: Element, factor: float, scale_inertia: bool) -> None:
    """Multiply a link's mass (and its rotational inertia) by factor; its CoM stays."""
    inertial = link.find("inertial")
    targets: list[tuple[Element, tuple[str, ...]]] = [(inertial.find("mass"), ("value",))]
    if scale_inertia:
        targets.append((inertial.find("inertia"), _INERTIA_KEYS))
    for element, keys in targets:
        if element is None:
            continue
        for key in keys:
            text = element.get(key)
            if text is None:
                continue
            try:
                value = float(text)
            except ValueError:
                raise RobotLoadError(
                    f"link '{link.get('name')}' (line {_line(element)}) has <{element.tag} "
                    f'{key}="{text}">, which is not a number; fix it before scaling.'
                ) from None
            element.set(key, _fmt(value * factor))


def add_inertia(tag: Element, delta: np.ndarray) -> None:
    """Add a symmetric 3 x 3 change [kg m^2] to an ``<inertia>`` element's six entries."""
    rows = (0, 0, 0, 1, 1, 2)
    cols = (0, 1, 2, 1, 2, 2)
    for key, i, j in zip(_INERTIA_KEYS, rows, cols, strict=True):
        try:
            value = float(tag.get(key, "0"))
        except ValueError:
            raise RobotLoadError(
                f'<inertia {key}="{tag.get(key)}"> (line {_line(tag)}) is not a number.'
            ) from None
        change = 0.5 * (delta[i, j] + delta[j, i])
        if change != 0.0:
            tag.set(key, _fmt(value + change))


def _payload_values(payload: Sequence[Any]) -> tuple[str, float, np.ndarray, np.ndarray]:
    """(link, mass, com, inertia) from (link, mass[, com[, inertia]]), checked."""
    if isinstance(payload, str | bytes) or not isinstance(payload, Sequence):
        raise RobotLoadError(
            f"payload must be (link, mass), (link, mass, com) or (link, mass, com, inertia); "
            f"got {payload!r}."
        )
    if not 2 <= len(payload) <= 4:
        raise RobotLoadError(
            f"payload must be (link, mass), (link, mass, com) or (link, mass, com, inertia); "
            f"got {len(payload)} items."
        )
    link = payload[0]
    if not isinstance(link, str):
        raise RobotLoadError(f"payload: the link must be a link name; got {link!r}.")
    mass = _positive(payload[1], "payload mass [kg]")
    com_value = payload[2] if len(payload) > 2 and payload[2] is not None else (0.0, 0.0, 0.0)
    try:
        com = np.array(com_value, dtype=float)
    except (TypeError, ValueError):
        com = np.array([np.nan])
    if com.shape != (3,) or not np.all(np.isfinite(com)):
        raise ShapeError(
            f"payload com must be 3 finite numbers [m] in the link's frame; got {com_value!r}."
        )
    value = payload[3] if len(payload) > 3 else None
    try:
        inertia = np.zeros((3, 3)) if value is None else np.array(value, dtype=float)
    except (TypeError, ValueError):
        inertia = np.array([np.nan])
    if inertia.shape == (3,):
        inertia = np.diag(inertia)
    if (
        inertia.shape != (3, 3)
        or not np.all(np.isfinite(inertia))
        or not np.allclose(inertia, inertia.T, atol=1e-12)
        or np.linalg.eigvalsh(inertia).min() < -1e-12 * max(1.0, float(np.abs(inertia).max()))
    ):
        raise ShapeError(
            "payload inertia must be None (a point mass), 3 principal moments or a symmetric "
            f"positive semi-definite 3 x 3 matrix [kg m^2] about its CoM; got {value!r}."
        )
    return link, mass, com, inertia


def _add_payload(root: Element, links: Mapping[str, Element], payload: Sequence[Any]) -> str:
    """Weld a link holding the payload's inertia to the named link; return the new link's name."""
    link, mass, com, inertia = _payload_values(payload)
    if link not in links:
        raise RobotLoadError(
            f"payload: '{link}' is not a link of the URDF (links: {sorted(links)})."
        )
    joints = {j.get("name") for j in root.findall("joint")}
    name = f"{link}_payload"
    if name in links or f"{name}_joint" in joints:
        raise RobotLoadError(
            f"payload: the URDF already has a link '{name}' or a joint '{name}_joint'; the "
            "payload link would take these names."
        )
    spacing = root[-2].tail if len(root) > 1 else "\n  "  # between elements, and at the end
    end = root[-1].tail if len(root) else "\n"
    if len(root):
        root[-1].tail = spacing
    body = etree.SubElement(root, "link", name=name)
    inertial = etree.SubElement(body, "inertial")
    etree.SubElement(inertial, "origin", xyz=" ".join(_fmt(x) for x in com), rpy="0 0 0")
    etree.SubElement(inertial, "mass", value=_fmt(mass))
    upper = (inertia[0, 0], inertia[0, 1], inertia[0, 2], inertia[1, 1], inertia[1, 2])
    etree.SubElement(
        inertial,
        "inertia",
        dict(zip(_INERTIA_KEYS, (_fmt(x) for x in (*upper, inertia[2, 2])), strict=True)),
    )
    joint = etree.SubElement(root, "joint", name=f"{name}_joint", type="fixed")
    etree.SubElement(joint, "parent", link=link)
    etree.SubElement(joint, "child", link=name)
    etree.SubElement(joint, "origin", xyz="0 0 0", rpy="0 0 0")
    for element in (body, joint):
        etree.indent(element, space="  ", level=1)
    body.tail, joint.tail = spacing, end
    return name


def link_masses(root: Element) -> dict[str, float]:
    """The mass of every link with an ``<inertial>`` [kg], by name (0 where no ``<mass>``)."""
    out: dict[str, float] = {}
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None or not link.get("name"):
            continue
        mass = inertial.find("mass")
        try:
            out[str(link.get("name"))] = float(mass.get("value", "0")) if mass is not None else 0.0
        except ValueError:
            continue
    return out


def resolve_filename(filename: str, source: Path, package_dirs: Sequence[Path]) -> str | None:
    """The absolute path of a mesh or texture named in a URDF, or ``None`` if it is not found.

    ``package://pkg/file`` is looked up as ``dir/pkg/file`` in each of ``package_dirs`` (as
    Pinocchio does), ``file://`` and absolute paths are kept, and a relative path is taken from
    the folder of the URDF.
    """
    if filename.startswith("package://"):
        rest = filename.removeprefix("package://")
        for folder in package_dirs:
            candidate = Path(folder) / rest
            if candidate.is_file():
                return str(candidate.resolve())
        return None
    plain = filename.removeprefix("file://")
    candidate = Path(plain) if os.path.isabs(plain) else source.parent / plain
    return str(candidate.resolve()) if candidate.is_file() else None


def modify(
    root: Element,
    *,
    source: Path,
    package_dirs: Sequence[Path],
    mass_scale: float = 1.0,
    link_mass_scale: Mapping[str, float] | None = None,
    scale_inertia: bool = True,
    payload: Sequence[Any] | None = None,
) -> list[str]:
    """Change a parsed URDF in place: scale link masses, add a payload, absolute mesh paths.

    Args:
        root: the ``<robot>`` element (from :func:`validate`).
        source: the file it was read from (relative mesh paths start from its folder).
        package_dirs: the folders where ``package://`` paths are looked up.
        mass_scale: factor on the mass and rotational inertia of every link with ``<inertial>``.
        link_mass_scale: further factors for some links, by name.
        scale_inertia: scale the rotational inertia about the CoM with the mass (a denser link);
            ``False`` keeps it (the added mass sits at the CoM).
        payload: ``(link, mass[, com[, inertia]])``: a link of that mass [kg], CoM [m] (in the
            named link's frame) and rotational inertia about its CoM [kg m^2] (``None``: a point
            mass; 3 principal moments; or a 3 x 3 matrix), welded to the named link.

    Returns:
        The mesh and texture file names that could not be found and were left as they were.

    Raises:
        RobotLoadError: a scale that is not a positive finite number, a link name that is not a
            link of the file or has no ``<inertial>``, a payload that is not (link, mass, ...).
        ShapeError: a payload com or inertia of the wrong shape or not symmetric PSD.
    """
    links = {str(e.get("name")): e for e in root.findall("link")}
    scale = _positive(mass_scale, "mass_scale")
    factors = {name: scale for name, e in links.items() if e.find("inertial") is not None}
    for name, value in dict(link_mass_scale or {}).items():
        factor = _positive(value, f"link_mass_scale['{name}']")
        if name not in links:
            raise RobotLoadError(
                f"link_mass_scale: '{name}' is not a link of the URDF (links: {sorted(links)})."
            )
        if name not in factors:
            raise RobotLoadError(
                f"link_mass_scale: link '{name}' (line {_line(links[name])} of '{source}') has "
                "no <inertial> element, hence no mass to scale; give it one."
            )
        factors[name] *= factor
    for name, factor in factors.items():
        if factor != 1.0:
            _scale_link(links[name], factor, scale_inertia)
    if payload is not None:
        _add_payload(root, links, payload)
    missing = []
    for element in root.iter("mesh", "texture"):
        filename = element.get("filename")
        if not filename:
            continue
        found = resolve_filename(filename, source, package_dirs)
        if found is None:
            missing.append(filename)
        else:
            element.set("filename", found)
    return missing


def write_atomic(root: Element, out: Path) -> None:
    """Write the ``<robot>`` element as a UTF-8 URDF file, atomically (temporary file, rename).

    Raises:
        RobotLoadError: the folder of ``out`` does not exist, or the file cannot be written.
    """
    if not out.parent.is_dir():
        raise RobotLoadError(
            f"cannot write '{out}': the folder '{out.parent}' does not exist; create it first."
        )
    if out.is_dir():
        raise RobotLoadError(f"cannot write '{out}': it is a folder; give a file name (.urdf).")
    tree = etree.ElementTree(root)
    try:
        _files.write_atomically(
            out,
            lambda fh: tree.write(fh, xml_declaration=True, encoding="utf-8", pretty_print=True),
        )
    except OSError as err:
        raise RobotLoadError(f"cannot write '{out}': {err}.") from err
