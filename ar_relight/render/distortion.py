"""Distort the overlay, not the frame: a pinhole render canvas and the remap into the real lens.

The renderer draws an ideal pinhole image (the *canvas*) and this module warps it onto the
camera's distorted frame, so the real frame is never resampled. For each frame pixel (u, v):
undistort it (OpenCV's model, iterated to 1e-12) to normalised coordinates (x, y), and read
the canvas at ``canvas_K @ (x, y, 1)`` with bilinear interpolation.

Convention
----------
Frame and canvas are both OpenCV images: pixel centres at integer coordinates, row 0 at the
top. The canvas keeps the frame's focal lengths (the same resolution at the image
centre) and shifts the principal point by whole pixels, so that the tight bounding box of
every frame pixel's canvas position lies 2 px inside each canvas edge (bilinear reads stay
inside it with a pixel to spare). With zero distortion the canvas *is* the frame.
"""

import cv2
import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.render.projection import check_intrinsics

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_MARGIN_PX = 2


class OverlayDistorter:
    """Pinhole canvas for rendering and the warp from it to the distorted camera frame.

    Parameters
    ----------
    K : (3, 3) array_like
        OpenCV intrinsics of the frame, pixels.
    dist : array_like or None
        OpenCV distortion coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, τx, τy]]]]);
        ``None`` or all zeros: no distortion.
    width, height : int
        Frame size in pixels.

    Attributes
    ----------
    canvas_K : (3, 3) float64
        Intrinsics of the pinhole canvas to render with.
    canvas_size : tuple of int
        Canvas (width, height) in pixels.
    identity : bool
        True when the lens has no distortion: the canvas is the frame and :meth:`apply` returns
        its argument unchanged.
    """

    def __init__(self, K, dist, width, height):
        K = check_intrinsics(K)
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise InputError("size", f"width and height must be positive, got {width}×{height}")
        dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
        if dist.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise InputError("dist", f"expected 4, 5, 8, 12 or 14 finite OpenCV coefficients, "
                                     f"got {dist.tolist()}")
        self.K, self.dist, self.width, self.height = K, dist, width, height
        self.identity = not np.any(dist)
        self._maps = self._forward = None
        if self.identity:
            self.canvas_K = K.copy()
            self.canvas_size = (width, height)
            return
        # Every frame pixel's normalised coordinates: needed for the maps anyway, and their
        # bound is the tight one (for a lens whose model is monotone it is the border's).
        gx, gy = np.meshgrid(np.arange(width, dtype=np.float64),
                             np.arange(height, dtype=np.float64))
        pts = np.stack([gx.ravel(), gy.ravel()], -1).reshape(-1, 1, 2)
        xy = cv2.undistortPoints(pts, K, dist, None, None, None,
                                 _UNDISTORT_CRITERIA).reshape(height, width, 2)
        if not np.all(np.isfinite(xy)):
            raise InputError("dist", "the lens model cannot be undistorted over the frame")
        # Canvas positions with the frame's K, then an integer shift (pixel grid kept).
        cu = K[0, 0] * xy[..., 0] + K[0, 2]
        cv = K[1, 1] * xy[..., 1] + K[1, 2]
        x_lo = int(np.floor(cu.min())) - _MARGIN_PX
        y_lo = int(np.floor(cv.min())) - _MARGIN_PX
        x_hi = int(np.ceil(cu.max())) + _MARGIN_PX
        y_hi = int(np.ceil(cv.max())) + _MARGIN_PX
        self.canvas_K = K.copy()
        self.canvas_K[0, 2] -= x_lo
        self.canvas_K[1, 2] -= y_lo
        self.canvas_size = (x_hi - x_lo + 1, y_hi - y_lo + 1)
        self._maps = ((cu - x_lo).astype(np.float32), (cv - y_lo).astype(np.float32))
        self._forward = self._forward_grid()

    def _forward_grid(self):
        """(fx, fy), each (canvas_h + 2, canvas_w + 2) float32: where the lens puts canvas
        pixel (x, y) at [y + 1, x + 1], for x from −1 to canvas_w and y from −1 to canvas_h
        (the canvas and the one-pixel ring around it that :meth:`frame_roi` reads)."""
        cw, ch = self.canvas_size
        gx, gy = np.meshgrid(np.arange(-1, cw + 1, dtype=np.float64),
                             np.arange(-1, ch + 1, dtype=np.float64))
        rays = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)], -1) @ \
            np.linalg.inv(self.canvas_K).T
        px, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K,
                                  self.dist)
        px = px.reshape(ch + 2, cw + 2, 2)
        return px[..., 0].astype(np.float32), px[..., 1].astype(np.float32)

    @property
    def maps(self):
        """(map_x, map_y): canvas coordinates of each frame pixel, each (height, width) float32
        (pixels, OpenCV convention); for the identity, the frame's own pixel grid."""
        if self._maps is None:  # made once, on first use
            self._maps = tuple(np.meshgrid(np.arange(self.width, dtype=np.float32),
                                           np.arange(self.height, dtype=np.float32)))
        return self._maps

    def _check_canvas(self, name, image, size):
        image = np.asarray(image)
        w, h = size
        if image.ndim not in (2, 3) or image.shape[:2] != (h, w) or (
                image.ndim == 3 and not 1 <= image.shape[2] <= 4):
            raise InputError(name, f"expected shape ({h}, {w}) or ({h}, {w}, C≤4), "
                                   f"got {tuple(image.shape)}")
        return image

    def _remap(self, image, map1, map2, fill):
        out = cv2.remap(image, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=(fill, fill, fill, fill))
        if image.ndim == 3 and out.ndim == 2:  # OpenCV drops a trailing axis of length 1
            out = out[..., None]
        return out

    def apply(self, canvas_image, fill=0.0):
        """Warp a whole canvas image onto the distorted frame (bilinear).

        Parameters
        ----------
        canvas_image : (canvas_h, canvas_w) or (canvas_h, canvas_w, C) array, C ≤ 4
            Any dtype ``cv2.remap`` takes (float32 in the renderer), row 0 at the top.
        fill : float
            Value read outside the canvas; no frame pixel reads there by construction.

        Returns
        -------
        (height, width[, C]) array of ``canvas_image``'s dtype
            For the identity, ``canvas_image`` itself (no copy).
        """
        image = self._check_canvas("canvas_image", canvas_image, self.canvas_size)
        if self.identity:
            return image
        return self._remap(image, *self._maps, fill)

    def frame_roi(self, canvas_roi):
        """The frame pixels whose bilinear read touches a canvas rectangle.

        Parameters
        ----------
        canvas_roi : (x0, y0, x1, y1) ints
            Canvas pixels ``x0 ≤ x < x1``, ``y0 ≤ y < y1``.

        Returns
        -------
        (x0, y0, x1, y1) ints or None
            Frame pixel box (ends exclusive), clipped to the frame; None when empty.
        """
        x0, y0, x1, y1 = (int(c) for c in canvas_roi)
        if self.identity:
            box = (max(x0, 0), max(y0, 0), min(x1, self.width), min(y1, self.height))
            return box if box[0] < box[2] and box[1] < box[3] else None
        # A frame pixel touches the ROI when its canvas position is within 1 px of a ROI
        # pixel: the canvas region [x0 - 1, x1] × [y0 - 1, y1]. The lens model is one-to-one
        # there, so that region's image is bounded by the image of its outline, read from
        # the forward grid at every whole canvas pixel: between two such samples the image
        # of a straight canvas line departs from their chord by under |x''| / 8 px, and the
        # 1 px of slack below covers any lens that bends a line's image by less than 8 px
        # per px² (a real lens bends it by thousandths of that).
        cw, ch = self.canvas_size
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, cw), min(y1, ch)
        if x0 >= x1 or y0 >= y1:
            return None
        fx, fy = self._forward  # index [y + 1, x + 1] is canvas pixel (x, y)
        ring = [np.s_[y0, x0:x1 + 2], np.s_[y1 + 1, x0:x1 + 2], np.s_[y0:y1 + 2, x0],
                np.s_[y0:y1 + 2, x1 + 1]]
        xs = np.concatenate([fx[r] for r in ring])
        ys = np.concatenate([fy[r] for r in ring])
        box = (max(int(np.floor(xs.min())) - 1, 0),
               max(int(np.floor(ys.min())) - 1, 0),
               min(int(np.ceil(xs.max())) + 2, self.width),
               min(int(np.ceil(ys.max())) + 2, self.height))
        return box if box[0] < box[2] and box[1] < box[3] else None

    def apply_roi(self, canvas_part, canvas_roi, fill=0.0, step=1):
        """Warp only a canvas rectangle; the canvas outside it is taken to hold ``fill``.

        Parameters
        ----------
        canvas_part : (y1 - y0, x1 - x0[, C]) array, C ≤ 4
            Canvas pixels of ``canvas_roi``, row 0 at the top.
        canvas_roi : (x0, y0, x1, y1) ints
            Inside the canvas, ends exclusive.
        fill : float
            The canvas value outside the rectangle (0 for radiance and alpha, 1 for a shadow
            ratio).
        step : int
            ``canvas_part`` and ``canvas_roi`` are of the canvas at 1/``step`` of its
            resolution (ceil(canvas_w / step) × ceil(canvas_h / step) pixels, pixel (i, j)
            centred on canvas position (step (j + ½) − ½, step (i + ½) − ½)), read
            bilinearly there: a smooth image drawn with fewer pixels.

        Returns
        -------
        frame_part : (fy1 - fy0, fx1 - fx0[, C]) array or None
            Frame pixels of ``frame_roi``; every frame pixel outside it equals ``fill``.
        frame_roi : (fx0, fy0, fx1, fy1) ints or None
            See :meth:`frame_roi`; None (and ``frame_part`` None) when nothing is in view.
        """
        x0, y0, x1, y1 = (int(c) for c in canvas_roi)
        step = int(step)
        cw, ch = self.canvas_size
        cw, ch = -(-cw // step), -(-ch // step)
        if not (0 <= x0 < x1 <= cw and 0 <= y0 < y1 <= ch):
            raise InputError("canvas_roi", f"{canvas_roi} is not a non-empty box inside the "
                                           f"{cw}×{ch} canvas")
        part = self._check_canvas("canvas_part", canvas_part, (x1 - x0, y1 - y0))
        if self.identity and step == 1:  # canvas == frame: the part is already the frame's
            return part, (x0, y0, x1, y1)
        # A frame pixel reading coarse position q touches the part for q within a coarse
        # pixel of it: canvas positions step (q + ½) − ½ within step of the ROI's.
        pad = (step - 1) / 2
        box = self.frame_roi(canvas_roi if step == 1 else (
            int(np.floor(step * (x0 - 1) + pad)) + 1, int(np.floor(step * (y0 - 1) + pad)) + 1,
            int(np.ceil(step * x1 + pad)), int(np.ceil(step * y1 + pad))))
        if box is None:
            return None, None
        fx0, fy0, fx1, fy1 = box
        mx, my = self.maps
        mx, my = mx[fy0:fy1, fx0:fx1], my[fy0:fy1, fx0:fx1]
        if step > 1:
            return self._remap(part, (mx + 0.5) / step - (0.5 + x0),
                               (my + 0.5) / step - (0.5 + y0), fill), box
        # Moving the origin to the ROI's corner subtracts whole pixels from float32 canvas
        # positions: exact wherever a position reads the part (within a pixel of it, where
        # position and shift are within a factor of 2 or both under 2), so the part is read
        # with the whole warp's weights.
        return self._remap(part, mx - np.float32(x0), my - np.float32(y0), fill), box
