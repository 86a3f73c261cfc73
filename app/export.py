"""Headless export: render a scenario into one self-contained HTML playback (opens from file://).

`python -m app export SCENE.toml OUT.html` steps simulation + estimator as fast as it can, draws
every 1/fps simulated seconds into a viser scene recorder and writes viser's standalone HTML
(scene, overlays and 3D labels; GUI panels are not part of a recording).
"""

from __future__ import annotations

import contextlib
import io
import os
import random
import time

import viser

from app.backend import BackendConfig, load_scenario
from app.server import robot_meshes
from app.simloop import run_offline
from app.view import LEGEND_HEX, SceneView
from estimator.files import atomic_write, check_output_path

CAMERA_POSITION = (1.9, 1.2, 1.35)
CAMERA_LOOK_AT = (0.0, 0.0, 0.8)


def with_legend(html: str, name: str, description: str, speed: float) -> str:
    """Add a fixed legend box to viser's standalone HTML (it does not depend on 3D labels)."""
    esc = {ord("<"): "&lt;", ord(">"): "&gt;", ord("&"): "&amp;"}
    box = (
        '<div id="proprioscope-legend" style="position:fixed;top:12px;right:12px;z-index:1000;'
        "background:rgba(255,255,255,0.92);border:1px solid #ccc;border-radius:6px;"
        'padding:8px 10px;font:13px sans-serif;max-width:360px;color:#222">'
        f"<b>{name.translate(esc)}</b><br>{description.translate(esc)}<br>"
        f"<i>played at {speed:g}x real time</i><br>"
        f'<span style="color:{LEGEND_HEX["truth"]}">&#9673;</span> true contacts '
        "(translucent sleeve and ball)<br>"
        f'<span style="color:{LEGEND_HEX["estimate"]}">&#9679;</span> estimated contacts '
        "(thin solid arrow and dot)<br>"
        f'<span style="color:{LEGEND_HEX["ft"]}">&#9679;</span> external force on each F/T '
        "segment<br>"
        "sky-blue link: collision isolated; yellow link: detected, not isolable</div>"
    )
    i = html.rfind("</body>")
    return html[:i] + box + html[i:] if i >= 0 else html + box


def export_scenario(
    scene_path: str,
    out_path: str,
    *,
    fps: float = 30.0,
    speed: float = 0.25,
    tail_s: float = 0.0,
    duration_s: float | None = None,
) -> tuple[str, str]:
    """Render a scenario file into a standalone HTML demo.

    Args:
        scene_path: scenario TOML (scenes' schema).
        out_path: output .html.
        fps: frames per second of the playback.
        speed: playback speed (simulated seconds per playback second; 0.25 = 4x slow motion).
        tail_s: extra simulated time after the scenario's duration [s].
        duration_s: simulate only this long instead of the scenario's duration [s].

    Returns:
        (absolute output path, short summary).
    """
    check_output_path(out_path, what="output", make_parents=True)  # before the work
    sc = load_scenario(scene_path)
    total_s = (sc.duration if duration_s is None else float(duration_s)) + tail_s
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # no URL banner: nobody browses it
        server = viser.ViserServer(
            host="127.0.0.1", port=random.randint(20000, 60000), verbose=False
        )
    try:
        server.scene.set_up_direction("+z")
        server.initial_camera.position = CAMERA_POSITION
        server.initial_camera.look_at = CAMERA_LOOK_AT
        view = SceneView(server)
        view.layers.labels = True
        view.layers.support = True  # the demos show the feet loads (static/README.md)
        state: dict = {"rec": None, "frames": 0, "last": None}

        def on_frame(frame) -> None:
            if frame.robot_info is not None:
                info = frame.robot_info
                visual, collision = robot_meshes(info)
                view.build_robot(visual, collision, link_body=info.link_body)
                if info.ranges is not None:
                    view.layers.fit_robot(info.height_m, info.ranges.click_default_n, info.weight_n)
            view.draw(frame)
            if state["rec"] is None:
                state["rec"] = server.get_scene_serializer()
            else:
                state["rec"].insert_sleep(1.0 / fps)  # one frame = speed / fps simulated
            state["frames"] += 1
            state["last"] = frame

        run_offline(BackendConfig(scenario=str(scene_path)), total_s, fps / speed, on_frame)
        html = with_legend(state["rec"].as_html(), sc.name, sc.description, speed)
    finally:
        server.stop()
    with atomic_write(out_path, "w") as fh:  # whole or not at all
        fh.write(html)
    last = state["last"]
    summary = (
        f"{state['frames']} frames over {total_s:.2f} s simulated, "
        f"played at {speed:g}x, "
        f"{len(html) / 1e6:.1f} MB, rendered in {time.perf_counter() - t0:.0f} s; "
        f"robot fell: {bool(last.fallen) if last else '?'}"
    )
    return os.path.abspath(out_path), summary
