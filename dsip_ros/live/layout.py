"""The Foxglove layout of the live view, written with the SDK's layout API.

``docs/foxglove-layout.json`` is this layout (``python -m dsip_ros.live.layout > docs/foxglove-layout.json``
writes it again; a test checks they agree): a 3D panel seen from above, centred on the ``junction``
frame, with the static scene, the vehicles and the planned trajectories; beside it the planner's
status as a log.
"""

from __future__ import annotations

import json

from dsip_ros.live import server

# a 4-lane junction with its 200 m arms fills the view from this distance; 8-lane ones too
CAMERA_DISTANCE_M = 260.0


def layout():
    import foxglove.layouts as fl

    scene_topics = {topic: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
                    for topic in (server.STATIC_TOPIC, server.VEHICLES_TOPIC, server.TRAJECTORIES_TOPIC)}
    three_d = fl.ThreeDeePanel(
        title="intersection",
        config=fl.ThreeDeeConfig(
            follow_tf="junction", follow_mode="follow-position",
            camera_state=fl.ThreeDeeCameraState(distance=CAMERA_DISTANCE_M, perspective=False, phi=0.0,
                                                theta_offset=0.0, target=(0.0, 0.0, 0.0)),
            scene=fl.BaseRendererSceneSettings(background_color="#1b1b1f"),
            topics=scene_topics,
        ),
    )
    status = fl.LogPanel(title="planner status",
                         config=fl.LogConfig(topic_to_render=server.STATUS_TOPIC, show_level=True,
                                             show_name=False, show_time=True))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d),
        fl.SplitItem(proportion=1, content=status),
    ]))


def layout_json() -> str:
    """The layout as indented JSON with a final newline (as the file in docs/ holds it)."""
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
