"""Where each output of a session goes in its Rerun recording, and the blueprint that shows them.

One Rerun recording per session: application id ``helpcue``, recording id the session id.
Everything is logged on one timeline, :data:`TIMELINE` (the session's originating time,
seconds); the SDK's wall-clock ``log_time`` is switched off, so a recording of the same
inputs holds the same data (what still differs between two files of it:
:class:`helpcue.viewer.session_log.SessionLog`). The entity tree (all values as the
engine produced them):

========================  ==============================  ==========================================
entity                    archetype                       what
========================  ==============================  ==========================================
``camera/image``          EncodedImage (JPEG)             a video frame (at most ``max_fps`` a second)
``camera/mesh``           Points2D                        the 468 face-mesh points on that frame (px)
``camera/iris``           Points2D                        the two iris centres (px)
``camera/gaze``           Arrows2D                        the gaze vector from each iris (px)
``gaze/angles``           Scalars [x, y]                  gaze angles (rad; x > 0 image right, y > 0 down)
``gaze/center``           Scalars [x, y]                  the calibrated Center: robot position + offset (rad)
``gaze_map/gaze``         Points2D                        the gaze angles as a point (rad, image orientation)
``gaze_map/center``       LineStrips2D                    the Center ellipse (rad)
``gaze/direction``        StateChange                     the direction an estimate saw (nine + ``None``)
``need``                  Scalars [P, threshold, 0/1]     P(need), the bundle's threshold, the decision
``need/decision``         StateChange                     ``needs help`` / ``fine``
``components``            Scalars [mutual, conf., lang.]  the three component values
``levels``                Scalars [Flow, 0, 1, 2, 3]      the five-level distribution (level bundles)
``attribution``           Scalars [mutual, conf., lang.]  drop in P(need) with that modality neutral
``status``                TextDocument (markdown)         the newest estimate in words
``speech/user``           TextLog                         a transcript, with its P(help) and source
``speech/robot``          TextLog                         the robot spoke (start - end)
========================  ==============================  ==========================================

Series names and colours are static (``SeriesLines``); P(need) is drawn in
:data:`P_NEED_COLOR`. The blueprint (:func:`blueprint`) puts the camera and the gaze map
on the left, the time series in the middle, and the states and text on the right; its
views and containers have fixed ids (the SDK would draw random ones), so every copy of
the layout holds the same entities.
"""

from __future__ import annotations

import uuid
from typing import Any

from helpcue.fusion import LEVEL_NAMES, MODALITIES

__all__ = [
    "APPLICATION_ID",
    "ATTRIBUTION",
    "CAMERA",
    "COMPONENTS",
    "DECISION",
    "DIRECTION",
    "ENTITIES",
    "GAZE_ANGLES",
    "GAZE_CENTER",
    "GAZE_MAP",
    "IMAGE",
    "IRIS",
    "LEVELS",
    "MESH",
    "NEED",
    "P_NEED_COLOR",
    "ROBOT_SPEECH",
    "SERIES",
    "STATUS",
    "TIMELINE",
    "USER_SPEECH",
    "blueprint",
]

APPLICATION_ID = "helpcue"
#: The one timeline: the session's originating time (a duration, seconds).
TIMELINE = "originating_time"

CAMERA = "camera"
IMAGE = "camera/image"
MESH = "camera/mesh"
IRIS = "camera/iris"
GAZE_ARROW = "camera/gaze"
GAZE_ANGLES = "gaze/angles"
GAZE_CENTER = "gaze/center"
GAZE_MAP = "gaze_map"
GAZE_MAP_POINT = "gaze_map/gaze"
GAZE_MAP_CENTER = "gaze_map/center"
DIRECTION = "gaze/direction"
NEED = "need"
DECISION = "need/decision"
COMPONENTS = "components"
LEVELS = "levels"
ATTRIBUTION = "attribution"
STATUS = "status"
USER_SPEECH = "speech/user"
ROBOT_SPEECH = "speech/robot"

#: Every entity a session's recording may hold.
ENTITIES: tuple[str, ...] = (
    IMAGE, MESH, IRIS, GAZE_ARROW, GAZE_ANGLES, GAZE_CENTER, GAZE_MAP_POINT, GAZE_MAP_CENTER, DIRECTION, NEED,
    DECISION, COMPONENTS, LEVELS, ATTRIBUTION, STATUS, USER_SPEECH, ROBOT_SPEECH,
)

#: The part of gaze-angle space the gaze map shows (rad; y > 0 down, as on the image).
GAZE_MAP_X_RAD = (-0.8, 0.8)
GAZE_MAP_Y_RAD = (-0.6, 0.9)
#: Colour of the P(need) line (RGB), distinctive so that a screenshot shows it was drawn.
P_NEED_COLOR = (230, 0, 230)
_COMPONENT_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44)]

#: The series of each multi-valued Scalars entity: (names, RGB colours), in value order.
SERIES: dict[str, tuple[list[str], list[tuple[int, int, int]]]] = {
    NEED: (["P(need)", "threshold", "needs help"], [P_NEED_COLOR, (150, 150, 150), (214, 39, 40)]),
    COMPONENTS: ([m.replace("_", " ") for m in MODALITIES], _COMPONENT_COLORS),
    ATTRIBUTION: ([m.replace("_", " ") for m in MODALITIES], _COMPONENT_COLORS),
    LEVELS: (["Flow" if n == "flow" else f"level {n}" for n in LEVEL_NAMES],
             [(120, 120, 120), (44, 160, 44), (188, 189, 34), (255, 127, 14), (214, 39, 40)]),
    GAZE_ANGLES: (["gaze x (rad)", "gaze y (rad)"], [(31, 119, 180), (23, 190, 207)]),
    GAZE_CENTER: (["Center x (rad)", "Center y (rad)"], [(140, 86, 75), (227, 119, 194)]),
}


def blueprint() -> Any:
    """The layout: camera and gaze map | P(need), components, levels, attribution, gaze |
    decision and direction states, status, speech."""
    import rerun.blueprint as rrb

    bp = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin=CAMERA, name="camera: mesh and gaze"),
                rrb.Spatial2DView(origin=GAZE_MAP, name="gaze angles and Center (rad)",
                                  visual_bounds=rrb.VisualBounds2D(x_range=GAZE_MAP_X_RAD, y_range=GAZE_MAP_Y_RAD)),
                row_shares=[3, 2],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin=NEED, contents=[f"/{NEED}"], name="P(need), threshold, decision"),
                rrb.TimeSeriesView(origin=COMPONENTS, name="components"),
                rrb.TimeSeriesView(origin=LEVELS, name="levels"),
                rrb.TimeSeriesView(origin=ATTRIBUTION, name="attribution"),
                rrb.TimeSeriesView(origin="gaze", contents=[f"/{GAZE_ANGLES}", f"/{GAZE_CENTER}"],
                                   name="gaze and Center"),
            ),
            rrb.Vertical(
                rrb.StateTimelineView(origin="/", contents=[f"/{DECISION}", f"/{DIRECTION}"],
                                      name="decision and gaze direction"),
                rrb.TextDocumentView(origin=STATUS, name="now"),
                rrb.TextLogView(origin="speech", name="speech"),
                row_shares=[2, 2, 3],
            ),
            column_shares=[3, 4, 3],
        ),
        rrb.SelectionPanel(state="collapsed"),
    )
    _fix_ids(bp.root_container, "root")
    return bp


#: The namespace of the layout's view and container ids (uuid5 of their place in the tree).
_LAYOUT_IDS = uuid.UUID("6f1d3c2e-8a4b-5e7f-9c0d-1a2b3c4d5e6f")


def _fix_ids(part: Any, place: str) -> None:
    """Give ``part`` (a container or view) and everything inside it the id of its place in
    the tree, instead of the random one the SDK gave it."""
    import rerun.blueprint as rrb

    part.id = uuid.uuid5(_LAYOUT_IDS, place)
    if isinstance(part, rrb.Container):
        for i, sub in enumerate(part.contents):
            _fix_ids(sub, f"{place}/{i}")
