"""An apartment (``sim/scene.py``'s ``ApartmentSpec``) as a MuJoCo MJCF model: walls, lintels,
ceiling, lights, procedurally textured floors, furniture built from boxes and cylinders, and
the robot's camera."""

from __future__ import annotations

from typing import Any

from navwm_cli.errors import SimError
from navwm_cli.sim.robot import RobotConfig
from navwm_cli.sim.scene import DOOR_HEIGHT, WALL_HALF_THICKNESS, WALL_HEIGHT, ApartmentSpec, Room, SceneObject


def _fmt(*values: float) -> str:
    """Numbers as an MJCF attribute string."""
    return " ".join(f"{v:.4g}" for v in values)


def _furniture_geoms(obj: SceneObject) -> list[tuple[str, tuple[float, ...], tuple[float, ...], str]]:
    """Visual parts of one object in its own frame: (type, size, pos, material)."""
    d, w, h = obj.half_size  # half depth (local x), half width (local y), half height
    body, dark, light = "obj", "dark", "light"
    parts: list[tuple[str, tuple[float, ...], tuple[float, ...], str]] = []
    box = "box"
    if obj.cls in ("sofa", "armchair"):
        seat_h = 0.22
        parts += [(box, (d, w, seat_h), (0, 0, seat_h), body),
                  (box, (0.1, w, h), (-d + 0.1, 0, h), body),
                  (box, (d, 0.08, 0.3), (0, w - 0.08, 0.3), body),
                  (box, (d, 0.08, 0.3), (0, -w + 0.08, 0.3), body),
                  (box, (d - 0.12, w - 0.16, 0.05), (0.1, 0, 2 * seat_h + 0.05), light)]
    elif obj.cls in ("table", "desk"):
        parts.append((box, (d, w, 0.025), (0, 0, 2 * h - 0.025), body))
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append((box, (0.03, 0.03, h - 0.025), (sx * (d - 0.05), sy * (w - 0.05), h - 0.025), dark))
        if obj.cls == "desk":
            parts.append((box, (0.01, w - 0.05, h * 0.4), (-d + 0.03, 0, h * 1.2), body))
    elif obj.cls == "chair":
        seat = 0.45
        parts.append((box, (d, w, 0.025), (0, 0, seat), body))
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append((box, (0.02, 0.02, seat / 2), (sx * (d - 0.03), sy * (w - 0.03), seat / 2), dark))
        parts.append((box, (0.025, w, (2 * h - seat) / 2), (-d + 0.025, 0, (2 * h + seat) / 2), body))
    elif obj.cls == "bed":
        parts += [(box, (d, w, 0.15), (0, 0, 0.15), dark),
                  (box, (d - 0.05, w - 0.03, 0.12), (0.02, 0, 0.42), body),
                  (box, (0.12, w * 0.8, 0.06), (-d + 0.25, 0, 0.58), light),
                  (box, (0.04, w, h), (-d + 0.04, 0, h), dark)]
    elif obj.cls in ("cabinet", "wardrobe", "fridge"):
        parts += [(box, (d, w, h - 0.03), (0, 0, h - 0.03), body),
                  (box, (d, w, 0.03), (0, 0, 2 * h - 0.03), dark if obj.cls == "cabinet" else body),
                  (box, (0.01, 0.005, h * 0.35), (d + 0.0, w * 0.05, h * 1.1), dark),
                  (box, (0.005, w - 0.02, 0.005), (d, 0, h), dark)]
        if obj.cls != "fridge":
            parts.append((box, (0.005, 0.004, h - 0.05), (d, 0, h), dark))
    elif obj.cls == "shelf":
        parts += [(box, (d, 0.02, h), (0, w - 0.02, h), body),
                  (box, (d, 0.02, h), (0, -w + 0.02, h), body),
                  (box, (0.01, w, h), (-d + 0.01, 0, h), dark)]
        n_boards = 5
        for k in range(n_boards):
            z = 0.02 + k * (2 * h - 0.04) / (n_boards - 1)
            parts.append((box, (d, w - 0.02, 0.015), (0, 0, z), body))
            if k < n_boards - 1:  # a row of "books"
                parts.append((box, (d * 0.7, w * 0.6, 0.1), (0, -w * 0.2, z + 0.115), light))
    elif obj.cls == "plant":
        pot_h = 0.18
        parts += [("cylinder", (d * 0.6, pot_h), (0, 0, pot_h), body),
                  ("ellipsoid", (d, w, h - pot_h), (0, 0, h + pot_h * 0.9), "leaf")]
    elif obj.cls == "lamp":
        parts += [("cylinder", (d * 0.7, 0.02), (0, 0, 0.02), dark),
                  ("cylinder", (0.015, h - 0.15), (0, 0, h - 0.15), dark),
                  ("cylinder", (d, 0.15), (0, 0, 2 * h - 0.15), body)]
    elif obj.cls == "tv stand":
        stand_h = 0.25
        parts += [(box, (d, w, stand_h), (0, 0, stand_h), body),
                  (box, (0.03, w * 0.9, h - stand_h - 0.05), (-d * 0.3, 0, h + stand_h + 0.05), "screen")]
    else:  # pragma: no cover - FURNITURE and this switch are kept in step
        parts.append((box, (d, w, h), (0, 0, h), body))
    return parts


def _floor_texture(room: Room, index: int) -> tuple[str, str]:
    """MJCF texture + material for a room's floor."""
    r, g, b = room.floor_rgb
    dark = _fmt(r * 0.8, g * 0.8, b * 0.8)
    base = _fmt(r, g, b)
    tex, mat = f"floor_tex{index}", f"floor_mat{index}"
    if room.floor_style == "wood":  # long planks: a stretched checker of two close browns
        t = (f'<texture name="{tex}" type="2d" builtin="checker" rgb1="{base}" rgb2="{dark}" '
             f'mark="random" random="0.08" markrgb="{_fmt(r * 0.6, g * 0.6, b * 0.6)}" width="256" height="256"/>')
        m = f'<material name="{mat}" texture="{tex}" texrepeat="0.5 4" texuniform="true" specular="0.3"/>'
    elif room.floor_style in ("tile", "small tile"):
        repeat = "2 2" if room.floor_style == "tile" else "4 4"
        grout = _fmt(r * 0.92, g * 0.92, b * 0.92)
        t = (f'<texture name="{tex}" type="2d" builtin="checker" rgb1="{base}" rgb2="{grout}" '
             f'mark="edge" markrgb="{_fmt(r * 0.55, g * 0.55, b * 0.55)}" width="256" height="256"/>')
        m = f'<material name="{mat}" texture="{tex}" texrepeat="{repeat}" texuniform="true" specular="0.5"/>'
    elif room.floor_style == "stone":
        t = (f'<texture name="{tex}" type="2d" builtin="checker" rgb1="{base}" rgb2="{dark}" '
             f'mark="random" random="0.15" markrgb="{_fmt(r * 1.2, g * 1.2, b * 1.2)}" width="256" height="256"/>')
        m = f'<material name="{mat}" texture="{tex}" texrepeat="1.5 1.5" texuniform="true" specular="0.2"/>'
    else:  # carpet: flat colour with dense speckle
        t = (f'<texture name="{tex}" type="2d" builtin="flat" rgb1="{base}" mark="random" random="0.35" '
             f'markrgb="{dark}" width="128" height="128"/>')
        m = f'<material name="{mat}" texture="{tex}" texrepeat="3 3" texuniform="true" specular="0"/>'
    return t, m


def to_mjcf(spec: ApartmentSpec, image_size: Any = RobotConfig.image_size, fovy_deg: float = RobotConfig.fov_deg,
            camera_height: float = RobotConfig.camera_height, ceiling: bool = True) -> str:
    """MJCF for the apartment with a mocap ``robot`` body carrying the ``eye`` camera.

    Rendering is tuned for software OpenGL: no shadows, no multisampling, one point light
    per room (up to 7) and a dim headlight.
    """
    if image_size < 1:
        raise SimError(f"image_size must be >= 1, got {image_size}")
    x0, y0, x1, y1 = spec.bounds
    extent = max(x1 - x0, y1 - y0)
    assets: list[str] = [
        '<texture name="wall_tex" type="2d" builtin="gradient" rgb1="1 1 1" rgb2="0.86 0.86 0.86" '
        'mark="random" random="0.01" markrgb="0.93 0.93 0.93" width="64" height="64"/>',
        '<texture name="leaf_tex" type="2d" builtin="checker" rgb1="0.12 0.45 0.15" '
        'rgb2="0.2 0.6 0.2" mark="random" random="0.2" markrgb="0.1 0.3 0.1" width="64" height="64"/>',
        '<material name="leaf" texture="leaf_tex" texrepeat="4 4" specular="0.1"/>',
        '<material name="ceiling" rgba="0.96 0.96 0.94 1" specular="0" emission="0.6"/>',
        '<material name="lintel" rgba="0.9 0.9 0.88 1" specular="0"/>',
        '<material name="screen" rgba="0.03 0.03 0.05 1" specular="0.8" shininess="0.9"/>',
    ]
    room_index = {room.name: i for i, room in enumerate(spec.rooms)}
    for i, room in enumerate(spec.rooms):
        assets += _floor_texture(room, i)
        assets.append(f'<material name="wall_mat{i}" texture="wall_tex" texrepeat="0.4 0.4" '
                      f'texuniform="true" rgba="{_fmt(*room.wall_rgb)} 1" specular="0.05"/>')
    geoms: list[str] = []
    for i, room in enumerate(spec.rooms):
        rx0, ry0, rx1, ry1 = room.rect
        geoms.append(f'<geom name="floor{i}" type="box" size="{_fmt((rx1 - rx0) / 2, (ry1 - ry0) / 2, 0.01)}" '
                     f'pos="{_fmt((rx0 + rx1) / 2, (ry0 + ry1) / 2, -0.01)}" material="floor_mat{i}"/>')
        light_z = WALL_HEIGHT - 0.3
        if i < 7:
            geoms.append(f'<light name="light{i}" type="point" pos="{_fmt((rx0 + rx1) / 2, (ry0 + ry1) / 2, light_z)}" '
                         'castshadow="false" diffuse="0.6 0.58 0.55" specular="0.1 0.1 0.1" '
                         'attenuation="1 0.03 0.02"/>')
    for k, wall in enumerate(spec.walls):
        geoms.append(f'<geom name="wall{k}" type="box" size="{_fmt(*wall.half_size, WALL_HEIGHT / 2)}" '
                     f'pos="{_fmt(*wall.center, WALL_HEIGHT / 2)}" material="wall_mat{room_index[wall.room]}"/>')
    for k, door in enumerate(spec.doors):
        half_h = (WALL_HEIGHT - DOOR_HEIGHT) / 2
        if door.axis == "x":
            size = (door.width / 2, WALL_HALF_THICKNESS, half_h)
        else:
            size = (WALL_HALF_THICKNESS, door.width / 2, half_h)
        geoms.append(f'<geom name="lintel{k}" type="box" size="{_fmt(*size)}" '
                     f'pos="{_fmt(*door.center, DOOR_HEIGHT + half_h)}" material="lintel"/>')
    if ceiling:
        geoms.append(f'<geom name="ceiling" type="box" size="{_fmt((x1 - x0) / 2, (y1 - y0) / 2, 0.02)}" '
                     f'pos="{_fmt((x0 + x1) / 2, (y0 + y1) / 2, WALL_HEIGHT + 0.02)}" material="ceiling"/>')
    for k, obj in enumerate(spec.objects):
        r, g, b = obj.rgb
        assets.append(f'<material name="obj{k}" rgba="{_fmt(r, g, b)} 1" specular="0.15"/>')
        assets.append(f'<material name="obj{k}_dark" rgba="{_fmt(r * 0.55, g * 0.55, b * 0.55)} 1" specular="0.1"/>')
        pale = _fmt(0.5 + r / 2, 0.5 + g / 2, 0.5 + b / 2)
        assets.append(f'<material name="obj{k}_light" rgba="{pale} 1" specular="0.1"/>')
        parts = []
        for j, (kind, size, pos, mat) in enumerate(_furniture_geoms(obj)):
            material = {"obj": f"obj{k}", "dark": f"obj{k}_dark", "light": f"obj{k}_light"}.get(mat, mat)
            parts.append(f'<geom name="obj{k}_{j}" type="{kind}" size="{_fmt(*size)}" '
                         f'pos="{_fmt(*pos)}" material="{material}"/>')
        geoms.append(f'<body name="obj{k}" pos="{_fmt(*obj.center, 0)}" euler="0 0 {obj.yaw:.6f}">'
                     + "".join(parts) + "</body>")
    buffer = max(int(image_size), 64)  # the offscreen buffer: a square holding the frame's longer side
    return f"""<mujoco model="{spec.name}">
  <compiler angle="radian"/>
  <statistic extent="{extent:.4g}" center="{_fmt((x0 + x1) / 2, (y0 + y1) / 2, 1.0)}"/>
  <visual>
    <global offwidth="{buffer}" offheight="{buffer}"/>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="{0.02 / extent:.6g}" zfar="{60.0 / extent:.6g}"/>
    <headlight ambient="0.38 0.38 0.38" diffuse="0.3 0.3 0.3" specular="0 0 0"/>
    <rgba haze="0.9 0.9 0.9 1"/>
  </visual>
  <default><geom contype="0" conaffinity="0"/></default>
  <asset>
    {chr(10).join('    ' + a for a in assets).strip()}
  </asset>
  <worldbody>
    {chr(10).join('    ' + g for g in geoms).strip()}
    <body name="robot" mocap="true" pos="{_fmt((x0 + x1) / 2, (y0 + y1) / 2, 0)}">
      <camera name="eye" pos="0 0 {camera_height:.4g}" xyaxes="0 -1 0 0 0 1" fovy="{fovy_deg:.6g}"/>
    </body>
  </worldbody>
</mujoco>
"""
