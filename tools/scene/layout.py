"""The Foxglove layout shipped in docs/foxglove-layout.json, built with the SDK's layout
types: the 3D scene (fleet/foxglove/scene switched on, so nothing is set by hand), a plot
of the formation error and the link table (fleet/foxglove/metrics). It fits a live bridge,
a replay through the bridge and a recording opened in Foxglove: all three use these topics.
``fleet foxglove --write-layout FILE`` writes it; a test checks the shipped copy is current.
"""

from __future__ import annotations

import json

import foxglove.layouts as fl

from fleetform.bus import keys


def fleet_layout() -> fl.Layout:
    scene = fl.ThreeDeePanel(
        title="fleet",
        config=fl.ThreeDeeConfig(
            follow_tf="world",
            topics={keys.FOXGLOVE_SCENE: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
            layers={"grid": fl.BaseRendererGridLayerSettings()},
            camera_state=fl.ThreeDeeCameraState(distance=12.0, phi=55.0, target=(-1.0, 0.0, 1.0),
                                                perspective=True)))
    error = fl.PlotPanel(
        title="formation error (cm)",
        config=fl.PlotConfig(paths=[fl.PlotSeries(
            value=f"{keys.FOXGLOVE_METRICS}.formation_error_cm", timestamp_method="receiveTime")],
            min_y_value=0.0))
    links = fl.TablePanel(title="links (j->i as i used them)",
                          config=fl.TableConfig(topic_path=f"{keys.FOXGLOVE_METRICS}.links"))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=scene),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=error), fl.SplitItem(content=links)]))]))


def layout_json() -> str:
    """The layout as the file holds it (indented, so a diff of it reads)."""
    return json.dumps(json.loads(fleet_layout().to_json()), indent=2) + "\n"
