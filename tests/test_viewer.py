"""Properties of the meshcat replay, its static HTML export and the live view (no browser)."""

from __future__ import annotations

import base64
import io
import json
import re
import subprocess
import sys
import time
import urllib.request
import warnings
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from adaptive_ctrl.exceptions import MissingExtraError, SensorError, ShapeError
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.viz.viewer import (
    GHOST_PATH,
    INSTALL_HINT,
    ROBOT_PATH,
    TRACE_PATH,
    LiveView,
    export_html,
    replay,
)

FPS = 30.0


# -- helpers ---------------------------------------------------------------------------------
def paper_motion(N: int = 189) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The synthetic run of the paper's arm: q(t) = [1 + 0.3 sin t, 0.5 + 0.3 cos t]."""
    t = np.linspace(0.0, 2.0 * np.pi, N)
    q = np.column_stack([1.0 + 0.3 * np.sin(t), 0.5 + 0.3 * np.cos(t)])
    q_d = np.column_stack([1.0 + 0.3 * np.sin(t + 0.4), 0.5 + 0.3 * np.cos(t + 0.4)])
    return t, q, q_d


def panda_motion(N: int = 151) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 3.0, N)
    q0 = np.array([0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8])
    wave = np.array([0.8, 0.4, 0.3, 0.4, 0.5, 0.3, 0.6])
    q = q0 + np.sin(2.0 * t)[:, None] * wave
    q_d = q0 + np.sin(2.0 * t + 0.3)[:, None] * wave
    return t, q, q_d


def page_commands(page: str) -> list[dict[str, Any]]:
    """The meshcat commands inlined in an exported page, decoded."""
    import umsgpack

    match = re.search(r"var commands = (\[.*?\]);", page, re.S)
    assert match is not None, "the page has no inlined command stream"
    return [umsgpack.unpackb(base64.b64decode(c)) for c in json.loads(match.group(1))]


def by_path(commands: list[dict[str, Any]], kind: str) -> dict[str, dict[str, Any]]:
    return {c["path"]: c for c in commands if c["type"] == kind}


def animation_clips(commands: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    animations = [c for c in commands if c["type"] == "set_animation"]
    assert len(animations) == 1
    return {a["path"]: a["clip"] for a in animations[0]["animations"]}


def track(clip: dict[str, Any], name: str) -> tuple[np.ndarray, np.ndarray]:
    (found,) = [tr for tr in clip["tracks"] if tr["name"] == "." + name]
    times = np.array([k["time"] for k in found["keys"]])
    values = np.array([k["value"] for k in found["keys"]])
    return times, values


def line_points(command: dict[str, Any]) -> np.ndarray:
    (geometry,) = command["object"]["geometries"]
    position = geometry["data"]["attributes"]["position"]
    return np.frombuffer(position["array"].data, dtype=np.float32).reshape(-1, 3)


def same_rotation(q1: np.ndarray, q2: np.ndarray) -> bool:
    """Whether two unit quaternions (x, y, z, w) are the same rotation."""
    return bool(abs(abs(float(np.dot(q1, q2))) - 1.0) < 1e-6)


class _References(HTMLParser):
    """Every URL an HTML page would fetch: src/href-like attributes and CSS url(...)."""

    URL_ATTRIBUTES = {"src", "href", "srcset", "data", "poster", "action", "background"}

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []
        self.tags: list[str] = []
        self._in_style = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        self._in_style = tag == "style"
        for name, value in attrs:
            if name in self.URL_ATTRIBUTES and value is not None:
                self.urls.append(value)
            if name == "style" and value:
                self.urls.extend(re.findall(r"url\(([^)]*)\)", value))

    def handle_endtag(self, tag: str) -> None:
        self._in_style = False

    def handle_data(self, data: str) -> None:
        if self._in_style:
            self.urls.extend(re.findall(r"url\(([^)]*)\)", data))
            self.urls.extend(re.findall(r"@import\s+['\"]?([^'\";]+)", data))


def command_urls(node: Any, key: str = "") -> list[str]:
    """Every URL-like value in a decoded command: fields named url/src/href, and resources."""
    out: list[str] = []
    if isinstance(node, dict):
        for k, v in node.items():
            if k in {"url", "src", "href"} and isinstance(v, str):
                out.append(v)
            elif k == "resources" and isinstance(v, dict):
                out.extend(str(x) for x in v.values() if x)
            else:
                out.extend(command_urls(v, k))
    elif isinstance(node, list):
        for v in node:
            out.extend(command_urls(v, key))
    return out


# -- fixtures --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def paper_arm():
    return load_arm("paper_2dof")


@pytest.fixture(scope="module")
def panda_arm():
    return load_arm("panda")


@pytest.fixture(scope="module")
def paper_page(tmp_path_factory, paper_arm):
    t, q, q_d = paper_motion()
    path = export_html(
        tmp_path_factory.mktemp("paper") / "paper.html",
        arm=paper_arm,
        t=t,
        q=q,
        q_d=q_d,
        overlays={"q": q, "q_d": q_d},
        fps=FPS,
    )
    text = path.read_text(encoding="utf-8")
    return SimpleNamespace(path=path, text=text, commands=page_commands(text), t=t, q=q, q_d=q_d)


@pytest.fixture(scope="module")
def panda_page(tmp_path_factory, panda_arm):
    t, q, q_d = panda_motion()
    path = export_html(
        tmp_path_factory.mktemp("panda") / "panda.html", arm=panda_arm, t=t, q=q, q_d=q_d
    )
    text = path.read_text(encoding="utf-8")
    return SimpleNamespace(path=path, text=text, commands=page_commands(text), t=t, q=q, q_d=q_d)


@pytest.fixture(params=["paper", "panda"])
def page(request, paper_page, panda_page):
    return paper_page if request.param == "paper" else panda_page


@pytest.fixture
def meshcat_server():
    """A meshcat.Visualizer with its own server subprocess, stopped after the test."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat

    vis = meshcat.Visualizer()
    yield vis
    process = vis.window.server_proc
    vis.window.zmq_socket.close(linger=0)
    process.terminate()
    process.wait(timeout=10)
    process.stdout.close()
    process.stderr.close()


def urdf_without_visuals(tmp_path: Path) -> Path:
    links = "".join(
        f'<link name="l{i}"><inertial><mass value="1"/>'
        '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>'
        for i in range(1, 4)
    )
    joints = "".join(
        f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/>'
        f'<origin xyz="{xyz}"/><axis xyz="0 1 0"/>'
        '<limit lower="-3" upper="3" effort="10" velocity="5"/></joint>'
        for i, xyz in ((1, "0 0 0.2"), (2, "0 0 0.3"), (3, "0.25 0 0"))
    )
    text = f'<robot name="bare"><link name="l0"/>{links}{joints}</robot>'
    path = tmp_path / "bare.urdf"
    path.write_text(text)
    return path


# -- the static export -----------------------------------------------------------------------
def test_export_fetches_nothing(page):
    """The exported page references no URL but data: URIs, in its HTML or its meshcat commands."""
    parser = _References()
    parser.feed(page.text)
    assert not {"iframe", "base", "object", "embed", "frame"} & set(parser.tags)
    external = [u for u in parser.urls if not u.strip("'\" ").startswith("data:")]
    assert external == []
    assert re.search(r"<script[^>]*\bsrc\s*=", page.text) is None
    in_commands = [u for c in page.commands for u in command_urls(c) if not u.startswith("data:")]
    assert in_commands == []


def test_export_inlines_meshcat_and_plays_in_real_time(paper_page):
    """The page inlines meshcat's viewer and an animation whose clock is the run's time."""
    assert "MeshCat.Viewer" in paper_page.text and len(paper_page.text) > 500_000
    clips = animation_clips(paper_page.commands)
    duration = paper_page.t[-1] - paper_page.t[0]
    for clip in clips.values():
        assert clip["fps"] == FPS
        times, _ = track(clip, "position")
        assert times[0] == 0.0
        assert times[-1] / FPS == pytest.approx(duration)
        assert np.all(np.diff(times) > 0)
        np.testing.assert_allclose(np.diff(times)[:-1], 1.0)  # one key per frame at FPS


def test_animation_places_the_arm_at_q(paper_page, paper_arm):
    """Key k of every arm geometry is its placement by Pinocchio at q(t0 + k / fps)."""
    model = pin.buildModelFromUrdf(str(paper_arm.urdf_path))
    geometry = pin.buildGeomFromUrdf(model, str(paper_arm.urdf_path), pin.GeometryType.VISUAL)
    data, geometry_data = model.createData(), geometry.createData()
    clips = animation_clips(paper_page.commands)
    t, q = paper_page.t, paper_page.q
    for k in (0, 17, 95, 160):
        qk = np.array([np.interp(t[0] + k / FPS, t, q[:, j]) for j in range(2)])
        pin.forwardKinematics(model, data, qk)
        pin.updateGeometryPlacements(model, data, geometry, geometry_data)
        for i, obj in enumerate(geometry.geometryObjects):
            clip = clips[f"{ROBOT_PATH}/visuals/{obj.name}"]
            _, positions = track(clip, "position")
            _, quaternions = track(clip, "quaternion")
            M = geometry_data.oMg[i]
            np.testing.assert_allclose(positions[k], M.translation, atol=1e-9)
            assert same_rotation(quaternions[k], pin.Quaternion(M.rotation).coeffs())


def test_ghost_is_a_translucent_copy_following_q_d(paper_page, paper_arm):
    """Every arm geometry has a translucent ghost twin, animated at q_d."""
    objects = by_path(paper_page.commands, "set_object")
    robot = {p.rsplit("/", 1)[1] for p in objects if p.startswith(f"{ROBOT_PATH}/visuals/")}
    ghost = {p.rsplit("/", 1)[1] for p in objects if p.startswith(f"{GHOST_PATH}/")}
    assert robot == ghost == {"base_0", "link1_0", "link2_0"}
    for name in ghost:
        (material,) = objects[f"{GHOST_PATH}/{name}"]["object"]["materials"]
        assert material["transparent"] is True
        assert material["opacity"] == pytest.approx(0.3)
    clips = animation_clips(paper_page.commands)
    _, tip_ghost = track(clips[f"{GHOST_PATH}/link2_0"], "position")
    _, tip_robot = track(clips[f"{ROBOT_PATH}/visuals/link2_0"], "position")
    model = paper_arm.model
    data = model.createData()
    pin.forwardKinematics(model, data, paper_page.q_d[0])
    centre = data.oMi[2].act(np.array([0.0, -0.225, 0.0]))  # link2's cylinder, per the URDF
    np.testing.assert_allclose(tip_ghost[0], centre, atol=1e-9)
    assert np.max(np.abs(tip_ghost - tip_robot)) > 0.05  # q_d leads q: the ghost is elsewhere


def test_trace_is_the_path_of_the_end_frame(paper_page, paper_arm):
    """The traced lines are the end frame's positions under q and under q_d, sample by sample."""
    objects = by_path(paper_page.commands, "set_object")
    model, data = paper_arm.model, paper_arm.model.createData()
    end = model.getFrameId(paper_arm.end_frame)
    for name, series in (("actual", paper_page.q), ("desired", paper_page.q_d)):
        command = objects[f"{TRACE_PATH}/{name}"]
        assert command["object"]["object"]["type"] == "Line"
        expected = []
        for row in series:
            pin.forwardKinematics(model, data, row)
            expected.append(pin.updateFramePlacement(model, data, end).translation.copy())
        np.testing.assert_allclose(line_points(command), np.array(expected), atol=1e-6)


def test_scene_is_turned_against_gravity(paper_page, paper_arm):
    """The scene transform takes the paper arm's up (+y, against gravity) to meshcat's +z."""
    (scene,) = [
        c
        for c in paper_page.commands
        if c["type"] == "set_transform" and c["path"] == "/meshcat/adaptive_ctrl"
    ]
    M = np.array(scene["matrix"]).reshape(4, 4).T
    np.testing.assert_allclose(M[:3, :3] @ (-paper_arm.gravity / 9.81), [0, 0, 1], atol=1e-12)


def test_overlay_plot_is_embedded_with_a_cursor(paper_page):
    """The overlay is an inline PNG beside the 3-D view, with the cursor that follows the time."""
    from PIL import Image

    srcs = re.findall(r'<img [^>]*src="data:image/png;base64,([^"]+)"', paper_page.text)
    assert len(srcs) == 1
    image = Image.open(io.BytesIO(base64.b64decode(srcs[0])))
    assert image.size[0] > 300 and image.size[1] > 200
    assert re.search(r'class="cursor" data-x0="0\.\d+" data-x1="0\.\d+"', paper_page.text)


def test_panda_meshes_are_inlined(panda_page, panda_arm):
    """Every visual mesh of the panda travels inside the page, as does the ghost's geometry."""
    objects = by_path(panda_page.commands, "set_object")
    urdf = str(panda_arm.urdf_path)
    full = pin.buildModelFromUrdf(urdf)
    dirs = [str(p) for p in panda_arm.package_dirs]
    visual = pin.buildGeomFromUrdf(full, urdf, pin.GeometryType.VISUAL, package_dirs=dirs)
    assert visual.ngeoms == 11
    for obj in visual.geometryObjects:
        inner = objects[f"{ROBOT_PATH}/visuals/{obj.name}"]["object"]["object"]
        assert inner["type"] == "_meshfile_object" and inner["format"] == "dae"
        assert inner["data"] == Path(obj.meshPath).read_text()
    collision = pin.buildGeomFromUrdf(full, urdf, pin.GeometryType.COLLISION, package_dirs=dirs)
    meshes = 0
    for obj in collision.geometryObjects:
        if obj.name.startswith(("panda_leftfinger", "panda_rightfinger")):
            continue  # the fingers' boxes are primitives
        (geometry,) = objects[f"{GHOST_PATH}/{obj.name}"]["object"]["geometries"]
        position = geometry["data"]["attributes"]["position"]
        assert len(position["array"].data) == 3 * 4 * obj.geometry.num_vertices
        assert "normal" not in geometry["data"]["attributes"]  # the browser computes them
        meshes += 1
    assert meshes == 9


def test_panda_hand_follows_link7(panda_page, panda_arm):
    """With the fingers locked, the hand mesh sits where the full model puts it (fingers at 0)."""
    urdf = str(panda_arm.urdf_path)
    full = pin.buildModelFromUrdf(urdf)
    dirs = [str(p) for p in panda_arm.package_dirs]
    visual = pin.buildGeomFromUrdf(full, urdf, pin.GeometryType.VISUAL, package_dirs=dirs)
    data, geometry_data = full.createData(), visual.createData()
    clips = animation_clips(panda_page.commands)
    t, q = panda_page.t, panda_page.q
    for k in (0, 40, 89):
        qk = np.array([np.interp(t[0] + k / FPS, t, q[:, j]) for j in range(7)])
        pin.forwardKinematics(full, data, np.concatenate([qk, [0.0, 0.0]]))
        pin.updateGeometryPlacements(full, data, visual, geometry_data)
        for name in ("panda_hand_0", "panda_leftfinger_0", "panda_link7_0"):
            _, positions = track(clips[f"{ROBOT_PATH}/visuals/{name}"], "position")
            M = geometry_data.oMg[visual.getGeometryId(name)]
            np.testing.assert_allclose(positions[k], M.translation, atol=1e-9)


def test_arm_without_visuals_gets_a_skeleton(tmp_path):
    """A URDF without visuals is drawn as cylinders between joint origins and joint spheres."""
    arm = load_arm(urdf_without_visuals(tmp_path))
    t = np.linspace(0.0, 1.0, 11)
    q = np.column_stack([np.sin(t), np.cos(t), t])
    path = export_html(tmp_path / "bare.html", arm=arm, t=t, q=q)
    objects = by_path(page_commands(path.read_text()), "set_object")
    heights = {}
    for p, command in objects.items():
        if p.startswith(f"{ROBOT_PATH}/visuals/link_to_"):
            (geometry,) = command["object"]["geometries"]
            assert geometry["type"] == "CylinderGeometry"
            heights[p.rsplit("link_to_", 1)[1]] = geometry["height"]
    assert heights == pytest.approx({"j1": 0.2, "j2": 0.3, "j3": 0.25})
    spheres = [p for p in objects if p.startswith(f"{ROBOT_PATH}/visuals/joint_")]
    assert len(spheres) == 3


_COLLADA_TRIANGLE = """<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="meter" meter="1"/><up_axis>Z_UP</up_axis></asset>
  <library_images>{images}</library_images>
  <library_geometries><geometry id="tri"><mesh>
    <source id="pos"><float_array id="pos-array" count="9">0 0 0 0.1 0 0 0 0.1 0</float_array>
      <technique_common><accessor source="#pos-array" count="3" stride="3">
        <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/>
      </accessor></technique_common></source>
    <vertices id="vtx"><input semantic="POSITION" source="#pos"/></vertices>
    <triangles count="1"><input semantic="VERTEX" source="#vtx" offset="0"/><p>0 1 2</p></triangles>
  </mesh></geometry></library_geometries>
  <library_visual_scenes><visual_scene id="scene"><node id="n"><instance_geometry url="#tri"/>
  </node></visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#scene"/></scene>
</COLLADA>
"""


def textured_arm(package: Path, textures: list[str], mesh_uri: str) -> Path:
    """A one-joint URDF in ``package`` whose visual is ``package/meshes/tri.dae``."""
    (package / "meshes").mkdir(parents=True)
    images = "".join(
        f'<image id="i{k}"><init_from>{name}</init_from></image>' for k, name in enumerate(textures)
    )
    (package / "meshes" / "tri.dae").write_text(_COLLADA_TRIANGLE.format(images=images))
    urdf = package / "arm.urdf"
    urdf.write_text(
        '<?xml version="1.0"?>\n<robot name="textured"><link name="base"/><link name="l1">'
        '<inertial><mass value="1"/><origin xyz="0.5 0 0"/><inertia ixx="0.01" ixy="0" ixz="0" '
        'iyy="0.01" iyz="0" izz="0.01"/></inertial>'
        f'<visual><geometry><mesh filename="{mesh_uri}"/></geometry></visual></link>'
        '<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>'
        '<axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="10" velocity="5"/></joint>'
        "</robot>\n"
    )
    return urdf


def mesh_resources(path: Path) -> dict[str, str]:
    """The texture resources of the Collada meshes in an exported page."""
    resources: dict[str, str] = {}
    for command in page_commands(path.read_text(encoding="utf-8")):
        resources.update(command.get("object", {}).get("object", {}).get("resources", {}))
    return resources


def test_a_mesh_texture_outside_its_folder_is_never_embedded(tmp_path):
    """Only textures inside the mesh's folder are read; others are dropped with a warning."""
    secret = tmp_path / "secret.png"
    secret.write_bytes(b"TOP SECRET 42")
    package = tmp_path / "pkg"
    urdf = textured_arm(
        package,
        [str(secret), "../../secret.png", "linked.png", "tex.png"],
        "meshes/tri.dae",
    )
    (package / "meshes" / "tex.png").write_bytes(b"a texture")
    (package / "meshes" / "linked.png").symlink_to(secret)
    t = np.linspace(0.0, 1.0, 11)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = export_html(tmp_path / "replay.html", arm=urdf, t=t, q=np.sin(t)[:, None])
    resources = mesh_resources(path)
    embedded = {k: base64.b64decode(v.split(",", 1)[1]) for k, v in resources.items() if v}
    assert embedded == {"tex.png": b"a texture"}
    assert set(resources) == {str(secret), "../../secret.png", "linked.png", "tex.png"}
    messages = [str(w.message) for w in caught]
    for name in (str(secret), "../../secret.png", "linked.png"):
        assert any(f"texture '{name}' lies outside the mesh's folder" in m for m in messages)
    assert all(str(package / "meshes" / "tri.dae") in m for m in messages if "texture" in m)
    assert base64.b64encode(b"TOP SECRET 42").decode() not in json.dumps(resources)


def test_run_never_embeds_a_texture_from_outside_the_mesh_folder(tmp_path, paper_arm):
    """`adaptive-ctrl run` on an arm whose Collada mesh names a secret file as its texture."""
    from adaptive_ctrl.cli import main
    from adaptive_ctrl.studies import paper_study

    secret = tmp_path / "secret.txt"
    secret.write_bytes(b"TOP SECRET 42")
    (tmp_path / "arm" / "meshes").mkdir(parents=True)
    images = f'<image id="i0"><init_from>{secret}</init_from></image>'
    (tmp_path / "arm" / "meshes" / "tri.dae").write_text(_COLLADA_TRIANGLE.format(images=images))
    source = Path(paper_arm.urdf_path).read_text()
    cylinder = '<geometry><cylinder radius="0.02" length="0.45"/></geometry>'
    assert source.count(cylinder) == 2
    urdf = tmp_path / "arm" / "arm.urdf"
    urdf.write_text(
        source.replace(cylinder, '<geometry><mesh filename="meshes/tri.dae"/></geometry>')
    )
    study = paper_study("a", duration=0.05).with_values({"robot.source": str(urdf)})
    (tmp_path / "study.toml").write_text(study.to_toml())
    out = tmp_path / "out"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["run", str(tmp_path / "study.toml"), "--out", str(out)]) == 0
    resources = mesh_resources(out / "replay.html")
    assert resources == {str(secret): ""}
    assert any(f"texture '{secret}' lies outside the mesh's folder" in str(w.message)
               for w in caught)  # fmt: skip


def test_a_package_mesh_may_use_textures_anywhere_in_its_package(tmp_path):
    """A ``package://`` mesh reads textures inside that package, not beside it."""
    package = tmp_path / "pkg"
    urdf = textured_arm(
        package, ["../textures/wood.png", "../../other/x.png"], "package://pkg/meshes/tri.dae"
    )
    (package / "textures").mkdir()
    (package / "textures" / "wood.png").write_bytes(b"wood")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.png").write_bytes(b"not in the package")
    t = np.linspace(0.0, 1.0, 11)
    with pytest.warns(UserWarning, match=r"texture '\.\./\.\./other/x\.png' lies outside"):
        path = export_html(tmp_path / "replay.html", arm=urdf, t=t, q=np.sin(t)[:, None])
    resources = mesh_resources(path)
    assert base64.b64decode(resources["../textures/wood.png"].split(",", 1)[1]) == b"wood"
    assert resources["../../other/x.png"] == ""


def test_joint_and_overlay_names_with_dollars_are_drawn_literally(tmp_path, paper_arm):
    r"""A joint named ``$\foo$`` (legal in a URDF) is a label, not mathtext that fails."""
    source = Path(paper_arm.urdf_path).read_text()
    urdf = tmp_path / "dollars.urdf"
    urdf.write_text(source.replace('name="shoulder"', 'name="$\\foo$"'))
    arm = load_arm(urdf)
    assert arm.joint_names[0] == "$\\foo$"
    t, q, q_d = paper_motion(40)
    path = export_html(tmp_path / "r.html", arm=arm, t=t, q=q, q_d=q_d, overlays={"$x^$": q})
    assert "Plots: $x^$ per joint" in path.read_text()


def test_result_like_object_is_replayed(tmp_path):
    """A Result-like object gives the arrays, the arm (by name) and named overlays."""
    t, q, q_d = paper_motion(60)
    result = SimpleNamespace(
        t=t,
        q=q,
        q_d=q_d,
        tau=np.cos(q),
        signals={"tau_hat": 0.9 * np.cos(q)},
        settings={},
        arm_name="paper_2dof",
    )
    path = export_html(tmp_path / "r.html", result, overlays=["tau", "tau_hat"])
    text = path.read_text()
    assert "<title>paper_2dof replay</title>" in text
    assert "Plots: tau, tau_hat per joint" in text
    assert any(p.startswith(GHOST_PATH) for p in by_path(page_commands(text), "set_object"))


def test_a_result_is_replayed_with_its_tracking_error(tmp_path):
    """A Result exports with the overlay the CLI asks for (e_q, a property of the Result)."""
    from adaptive_ctrl.sim.results import Result

    t, q, q_d = paper_motion(50)
    zeros = np.zeros_like(q)
    result = Result(
        t=t,
        q=q,
        q_dot=zeros,
        tau=zeros,
        u=zeros,
        q_d=q_d,
        q_d_dot=zeros,
        q_d_ddot=zeros,
        meas_q=q,
        meas_q_dot=zeros,
        signals={"tau_hat": zeros},
        arm_name="paper_2dof",
    )
    path = export_html(tmp_path / "result.html", result, overlays=["e_q", "tau_hat"], title="run")
    text = path.read_text()
    assert "<title>run</title>" in text and "Plots: e_q, tau_hat per joint" in text


def test_unknown_overlay_names_the_available_signals(tmp_path):
    t, q, _ = paper_motion(20)
    result = SimpleNamespace(t=t, q=q, q_d=None, signals={"tau_hat": q}, arm_name="paper_2dof")
    with pytest.raises(SensorError, match=r"no signal 'z1'.*\['tau_hat'\]"):
        export_html(tmp_path / "x.html", result, overlays=["z1"])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"q": np.zeros((40, 3))}, r"q has shape \(40, 3\).*needs shape \(40, 2\)"),
        ({"q": np.zeros((39, 2))}, r"q has shape \(39, 2\).*needs shape \(40, 2\)"),
        ({"q_d": np.zeros((40,))}, r"q_d has shape \(40,\).*needs shape \(40, 2\)"),
        ({"t": np.zeros(40)}, r"t must increase strictly"),
        ({"t": np.zeros((40, 1))}, r"t has shape \(40, 1\)"),
        ({"q": np.full((40, 2), np.nan)}, r"q has non-finite entries from row 0"),
        ({"overlays": {"tau": np.zeros((40, 7))}}, r"overlay 'tau' has shape \(40, 7\)"),
    ],
)
def test_shapes_are_validated(tmp_path, paper_arm, change, message):
    """Arrays whose shapes do not match t and the arm's n joints raise ShapeError."""
    t, q, q_d = paper_motion(40)
    arrays = {"t": t, "q": q, "q_d": q_d} | change
    with pytest.raises(ShapeError, match=message):
        export_html(tmp_path / "x.html", arm=paper_arm, **arrays)


def test_fps_must_be_positive(tmp_path, paper_arm):
    t, q, _ = paper_motion(10)
    with pytest.raises(ValueError, match="fps"):
        export_html(tmp_path / "x.html", arm=paper_arm, t=t, q=q, fps=0.0)


def test_an_arm_is_required(tmp_path):
    t, q, _ = paper_motion(10)
    with pytest.raises(TypeError, match="needs an arm"):
        export_html(tmp_path / "x.html", t=t, q=q)


# -- the optional dependency -----------------------------------------------------------------
def test_missing_meshcat_raises_missing_extra(monkeypatch, tmp_path, paper_arm):
    """Without meshcat every entry point raises MissingExtraError with the install hint."""
    monkeypatch.setitem(sys.modules, "meshcat", None)
    t, q, _ = paper_motion(10)
    calls = [
        lambda: export_html(tmp_path / "x.html", arm=paper_arm, t=t, q=q),
        lambda: replay(arm=paper_arm, t=t, q=q),
        lambda: LiveView(paper_arm),
    ]
    for call in calls:
        with pytest.raises(MissingExtraError) as info:
            call()
        assert isinstance(info.value, ImportError)
        assert 'pip install "adaptive-ctrl[viewer]"' in str(info.value)
        assert INSTALL_HINT in str(info.value)


def test_core_package_does_not_import_meshcat():
    """Importing the package, its arm module or even its viewer module leaves meshcat unloaded."""
    code = (
        "import sys, importlib, pkgutil\n"
        "import adaptive_ctrl, adaptive_ctrl.model.arm, adaptive_ctrl.viz.viewer\n"
        "assert 'meshcat' not in sys.modules, 'meshcat imported by the core package'\n"
        "for info in pkgutil.walk_packages(adaptive_ctrl.__path__, 'adaptive_ctrl.'):\n"
        "    try:\n"
        "        importlib.import_module(info.name)\n"
        "    except Exception:\n"
        "        pass  # a module under construction; its own tests report it\n"
        "    assert 'meshcat' not in sys.modules, f'meshcat imported by {info.name}'\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


# -- a meshcat server ------------------------------------------------------------------------
def server_scene(vis: Any) -> list[dict[str, Any]]:
    """The commands a meshcat server holds for a browser that connects (its static page)."""
    import umsgpack

    page = vis.static_html()
    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([^"]+)"\)', page)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def test_replay_serves_the_scene_on_localhost(paper_arm):
    """replay() starts a meshcat server whose page is on localhost; close() stops it."""
    t, q, q_d = paper_motion(40)
    rep = replay(arm=paper_arm, t=t, q=q, q_d=q_d)
    try:
        assert rep.url is not None and rep.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(rep.url, timeout=10) as response:
            assert b"MeshCat.Viewer" in response.read()
        commands = page_commands(rep.html())
        assert any(c["type"] == "set_animation" for c in commands)
        assert rep.duration == pytest.approx(2.0 * np.pi)
    finally:
        rep.close()
    with pytest.raises(OSError):
        urllib.request.urlopen(rep.url, timeout=2)


def test_replay_draws_in_a_given_viewer(meshcat_server, paper_arm):
    """Given a meshcat.Visualizer, replay() draws the arm, ghost, traces and animation in it."""
    t, q, q_d = paper_motion(40)
    rep = replay(arm=paper_arm, t=t, q=q, q_d=q_d, viewer=meshcat_server)
    assert rep.url == meshcat_server.url()
    held = server_scene(meshcat_server)
    paths = {c["path"] for c in held if c["type"] == "set_object"}
    assert {f"{ROBOT_PATH}/visuals/link2_0", f"{GHOST_PATH}/link2_0"} <= paths
    assert {f"{TRACE_PATH}/actual", f"{TRACE_PATH}/desired"} <= paths
    assert any(c["type"] == "set_animation" for c in held)
    rep.close()  # leaves the given server running
    assert meshcat_server.window.server_proc.poll() is None


# -- the live view ---------------------------------------------------------------------------
def test_live_view_throttles_and_shows_the_last_state(paper_arm):
    """The callback draws at most rate_hz times a second; the server then holds the last q."""
    with LiveView(paper_arm) as live:
        assert live.url.startswith("http://127.0.0.1:")
        callback = live.as_callback(rate_hz=30.0)
        start = time.monotonic()
        calls = 0
        sim_t = 0.0
        while time.monotonic() - start < 0.4:
            q = np.array([1.0 + 0.3 * np.sin(sim_t), 0.5 + 0.3 * np.cos(sim_t)])
            callback(sim_t, q, q + 0.1)
            calls += 1
            sim_t += 0.001
            time.sleep(0.0005)
        elapsed = time.monotonic() - start
        assert calls > 100
        assert 2 <= live.updates <= 30.0 * elapsed + 2
        last = np.array([0.3, -0.7])
        live.update(1.0, last, last + 0.2)
        assert live.time == 1.0
        held = {c["path"]: c for c in server_scene(live.visualizer) if c["type"] == "set_transform"}
        model, data = paper_arm.model, paper_arm.model.createData()
        pin.forwardKinematics(model, data, last)
        M = np.array(held[f"{ROBOT_PATH}/visuals/link2_0"]["matrix"]).reshape(4, 4).T
        link2 = paper_arm.model.createData()
        geometry = pin.buildGeomFromUrdf(model, str(paper_arm.urdf_path), pin.GeometryType.VISUAL)
        geometry_data = geometry.createData()
        pin.forwardKinematics(model, link2, last)
        pin.updateGeometryPlacements(model, link2, geometry, geometry_data)
        expected = geometry_data.oMg[geometry.getGeometryId("link2_0")].homogeneous
        np.testing.assert_allclose(M, expected, atol=1e-6)
        properties = [c for c in server_scene(live.visualizer) if c["type"] == "set_property"]
        ghost_visible = [c["value"] for c in properties if c["path"] == GHOST_PATH]
        assert ghost_visible[-1] is True
        with pytest.raises(ShapeError, match=r"q has shape \(3,\)"):
            live.update(2.0, [0.0, 0.0, 0.0])


def test_a_running_simulation_streams_to_the_live_view(paper_arm):
    """simulate(..., callback=LiveView(arm).as_callback()) draws the run while it is computed."""
    from adaptive_ctrl.control.baselines import PDGravity
    from adaptive_ctrl.model.actuators import Actuator
    from adaptive_ctrl.model.nonminimal import NonMinimalModel
    from adaptive_ctrl.sim.simulator import simulate
    from adaptive_ctrl.sim.trajectories import PaperTrajectory

    model = NonMinimalModel(paper_arm)
    controller = PDGravity(model, Actuator.paper(), Kp=50.0, Kd=10.0)
    with LiveView(paper_arm) as live:
        result = simulate(
            paper_arm, Actuator.paper(), controller, PaperTrajectory(), duration=0.5,
            callback=live.as_callback(rate_hz=1000.0),
        )  # fmt: skip
        assert live.updates >= 2
        assert live.time == pytest.approx(result.t[-1], abs=0.1)
