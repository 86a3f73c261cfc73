"""Aiming helpers for scripted clients (tests, soak): rays onto a link, pixel projection."""

from __future__ import annotations

import numpy as np
import trimesh

from app.picking import pick

_MESH_CACHE: dict[tuple, dict[str, trimesh.Trimesh]] = {}


def _meshes(robot_info) -> dict[str, trimesh.Trimesh]:
    """trimesh objects of a robot's collision meshes, built once per robot (building them per
    call made a long soak run grow by ~0.2 MB per click)."""
    key = (robot_info.name, robot_info.urdf_path, tuple(sorted(robot_info.collision_meshes)))
    meshes = _MESH_CACHE.get(key)
    if meshes is None:
        if len(_MESH_CACHE) > 4:
            _MESH_CACHE.clear()
        meshes = {
            k: trimesh.Trimesh(v, f, process=False)
            for k, (v, f) in robot_info.collision_meshes.items()
        }
        _MESH_CACHE[key] = meshes
    return meshes


def link_center_world(robot_info, frame, link: str) -> np.ndarray:
    """(3,) world centre of a link's collision geometry (mean of its vertices) [m]."""
    v, _ = robot_info.collision_meshes[link]
    pose = frame.link_poses_world[link]
    return pose[:3, :3] @ np.asarray(v, float).mean(axis=0) + pose[:3, 3]


def ray_onto_link(
    robot_info, frame, link: str, *, distance: float = 2.0, rng=None, tries: int = 64
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A ray whose first hit on the posed collision geometry is `link`.

    Returns (origin_world, direction_world, hit_world) or None if no unobstructed ray was found.
    Directions are tried from the horizontal ring first, then random ones.
    """
    meshes = _meshes(robot_info)
    c = link_center_world(robot_info, frame, link)
    rng = rng or np.random.default_rng(0)
    dirs = [np.array([np.cos(a), np.sin(a), 0.15]) for a in np.linspace(0, 2 * np.pi, 12, False)]
    dirs += [rng.normal(size=3) for _ in range(tries)]
    for d in dirs:
        d = d / np.linalg.norm(d)
        origin = c + distance * d
        hit_link, hit = pick(meshes, frame.link_poses_world, origin, -d)
        if hit_link == link:
            return origin, -d, hit
    return None


def project_to_pixel(camera, point_world) -> tuple[float, float] | None:
    """Pixel (x right, y down) of a world point in a viser client's camera, or None if behind.

    viser's camera pose is T_world_camera in the OpenCV convention (+Z forward, +Y down), with a
    vertical field of view `fov` [rad] over `image_height` pixels.
    """
    import viser.transforms as vtf

    R = vtf.SO3(np.asarray(camera.wxyz)).as_matrix()
    p_cam = R.T @ (np.asarray(point_world, float) - np.asarray(camera.position))
    if p_cam[2] <= 1e-6:
        return None
    h, w = camera.image_height, camera.image_width
    f = 0.5 * h / np.tan(0.5 * camera.fov)
    return (w / 2 + f * p_cam[0] / p_cam[2], h / 2 + f * p_cam[1] / p_cam[2])


def visible_pixel(robot_info, frame, camera, link: str) -> tuple[float, float] | None:
    """Pixel where `camera` sees a surface point of `link` first (no other link in front)."""
    meshes = _meshes(robot_info)
    c = link_center_world(robot_info, frame, link)
    eye = np.asarray(camera.position, float)
    offsets = [np.zeros(3)] + [np.random.default_rng(i).normal(0, 0.04, 3) for i in range(20)]
    for off in offsets:
        target = c + off
        d = (target - eye) / np.linalg.norm(target - eye)
        hit_link, hit = pick(meshes, frame.link_poses_world, eye, d)
        if hit_link == link:
            return project_to_pixel(camera, hit)
    return None
