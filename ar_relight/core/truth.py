"""The format of a recording's truth frames (``truth/truth.json`` "composites"): written by
the stand-in world (``world.truth``), read by the evaluation (``evaluate.frames``).

Convention
----------
Each truth frame is cropped to ``crop_xywh`` of the AR frame; ``object_box_xywh`` (relative to
the crop) is the box around the object's pixels, where the 8-bit PNG shows what the camera
would have delivered (its sensor noise included). It stores, as float16 EXR:
radiance before the sensor on the object's pixels (0 elsewhere), and per-channel shadow ratios
(radiance with the object over radiance without it) where their luminance is below
:data:`STORED_RATIO` off the object (exactly 1 elsewhere); and, on the object's pixels,
its radiance under direct light only and alone without table or board. A table pixel is in
the shadow where the luminance ratio is below :data:`SHADOW_PIXEL_RATIO`.
"""

# Below this a table pixel is in the object's shadow: 2 %, above the 8-bit step and the
# truth's own noise in the ratio (< 1 %).
SHADOW_PIXEL_RATIO = 0.98
# Ratios are kept below this (a margin above SHADOW_PIXEL_RATIO for the noise).
STORED_RATIO = 0.995
# truth.json key -> file suffix of a truth frame's renders.
TRUTH_FILES = {"radiance": "radiance", "ratio": "ratio", "radiance_direct": "direct",
               "radiance_no_table": "no_table"}
