"""The meshes the browser draws: welded vertices, simplified to a triangle budget."""

import numpy as np
import trimesh

from app.assets import LinkMesh, display_meshes, weld_vertices


def test_welding_keeps_every_triangle_and_stores_each_position_once():
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    corners = box.vertices[box.faces].reshape(-1, 3)  # each triangle with its own 3 corners
    faces = np.arange(len(corners)).reshape(-1, 3)
    v, f = weld_vertices(corners, faces)
    assert len(v) == 8 and len(f) == len(box.faces)
    np.testing.assert_allclose(v[f].reshape(-1, 3), corners, atol=1e-7)


def test_display_meshes_meet_the_budget_and_keep_the_shape():
    ball = trimesh.creation.icosphere(subdivisions=5, radius=0.1)  # 20480 triangles
    small = trimesh.creation.box(extents=(0.05, 0.05, 0.05))  # 12: below MIN_BODY_FACES
    meshes = {
        name: LinkMesh(
            link=name,
            vertices_link=np.asarray(m.vertices, np.float32),
            faces=np.asarray(m.faces, np.uint32),
            color=(1, 2, 3),
        )
        for name, m in (("ball", ball), ("box", small))
    }
    out = display_meshes(meshes, max_faces=2000)
    assert 1000 < len(out["ball"].faces) <= 2200
    assert len(out["box"].faces) == 12 and out["ball"].color == (1, 2, 3)
    r = np.linalg.norm(out["ball"].vertices_link, axis=1)
    np.testing.assert_array_less(np.abs(r - 0.1), 0.003)  # still the ball, within 3 mm
    assert display_meshes(meshes, max_faces=10**6)["ball"] is meshes["ball"]  # under budget


def test_no_robot_mesh_colour_is_near_a_contact_or_estimate_colour():
    # the page tells truth, estimate, F/T and detection apart by colour; a robot part of one of
    # those colours would read as a contact (TALOS's grippers are orange, G1 is grey)
    import estimator
    from app.assets import load_urdf_meshes
    from app.view import DETECTED_TINT, EST_COLOR, FT_COLOR, TRUE_COLOR, UNSURE_COLOR

    palette = np.array([TRUE_COLOR, EST_COLOR, FT_COLOR, UNSURE_COLOR, DETECTED_TINT], float)
    for name in ("talos", "g1"):
        robot = estimator.load_robot(name)
        meshes = load_urdf_meshes(robot.urdf_path, tuple(robot.package_dirs), "visual")
        colours = np.array(sorted({m.color for m in meshes.values()}), float)
        assert len(colours) >= 2
        # a grey (no hue: channels within 20 of each other) reads as no palette colour; a
        # coloured part must be far from every palette colour
        hued = colours[np.ptp(colours, axis=1) > 20.0]
        assert len(hued) < len(colours)  # TALOS's and G1's bodies are grey
        distance = np.linalg.norm(hued[:, None, :] - palette[None, :, :], axis=2)
        assert distance.size == 0 or distance.min() > 100.0, (name, hued, distance.min())
