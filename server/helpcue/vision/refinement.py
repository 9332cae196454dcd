"""478 refined landmarks from the attention mesh's six landmark outputs.

``face_landmark_with_attention.onnx`` returns the 468-point mesh plus separately
regressed lips (80 points), both eye regions (71 each) and both irises (5 each), all in
crop pixels. MediaPipe merges them (its ``LandmarksRefinementCalculator`` configured in
``tensors_to_face_landmarks_with_attention.pbtxt``): lips and eye points overwrite the
x, y of the mesh points listed below and keep the mesh's z; the irises become points
468–472 (image-left eye, the subject's right) and 473–477, each with the mean mesh z
of its eye's 16 contour points. The index lists are the same as the ``subset_idxs``
of the model's ``Landmarks2TransformMatrix`` operators (checked by the tests).
"""

from __future__ import annotations

import numpy as np

__all__ = ["EYE_LEFT_IMAGE", "EYE_RIGHT_IMAGE", "IRIS_CENTRES", "LIPS", "N_REFINED", "refine_landmarks"]

#: Mesh indices the lips output (80 points) refines.
LIPS: tuple[int, ...] = (
    61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 185, 40, 39, 37, 0, 267, 269, 270, 409,
    78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 191, 80, 81, 82, 13, 312, 311, 310, 415,
    76, 77, 90, 180, 85, 16, 315, 404, 320, 307, 306, 184, 74, 73, 72, 11, 302, 303, 304, 408,
    62, 96, 89, 179, 86, 15, 316, 403, 319, 325, 292, 183, 42, 41, 38, 12, 268, 271, 272, 407,
)
#: Mesh indices of the eye on the image's left (the subject's right eye; MediaPipe's
#: "left eye" output): 16 contour points first, then halos and the brow.
EYE_LEFT_IMAGE: tuple[int, ...] = (
    33, 7, 163, 144, 145, 153, 154, 155, 133, 246, 161, 160, 159, 158, 157, 173,
    130, 25, 110, 24, 23, 22, 26, 112, 243, 247, 30, 29, 27, 28, 56, 190,
    226, 31, 228, 229, 230, 231, 232, 233, 244, 113, 225, 224, 223, 222, 221, 189,
    35, 124, 46, 53, 52, 65, 143, 111, 117, 118, 119, 120, 121, 128, 245, 156, 70, 63, 105, 66, 107, 55, 193,
)
#: Mesh indices of the eye on the image's right, in the same order.
EYE_RIGHT_IMAGE: tuple[int, ...] = (
    263, 249, 390, 373, 374, 380, 381, 382, 362, 466, 388, 387, 386, 385, 384, 398,
    359, 255, 339, 254, 253, 252, 256, 341, 463, 467, 260, 259, 257, 258, 286, 414,
    446, 261, 448, 449, 450, 451, 452, 453, 464, 342, 445, 444, 443, 442, 441, 413,
    265, 353, 276, 283, 282, 295, 372, 340, 346, 347, 348, 349, 350, 357, 465, 383, 300, 293, 334, 296, 336, 285, 417,
)
#: Indices of the two iris centres (image-left eye, image-right eye) among the 478.
IRIS_CENTRES: tuple[int, int] = (468, 473)
N_REFINED = 478
_CONTOUR = 16  # the eye's own contour: the first 16 indices of each eye list

_LIPS = np.array(LIPS)
_EYES = (np.array(EYE_LEFT_IMAGE), np.array(EYE_RIGHT_IMAGE))


def refine_landmarks(mesh: np.ndarray, lips: np.ndarray, eye_left: np.ndarray, eye_right: np.ndarray,
                     iris_left: np.ndarray, iris_right: np.ndarray) -> np.ndarray:
    """Merge the model's outputs into ``(478, 3)`` points (crop pixels, z scaled like x).

    ``mesh`` has 1404 values (468 × x, y, z), ``lips`` 160, each eye 142 and each iris 10
    (x, y pairs); any leading batch-of-one axes are ignored. "Left" means the image's left.
    """
    out = np.empty((N_REFINED, 3), np.float64)
    out[:468] = mesh.reshape(468, 3)
    out[_LIPS, :2] = lips.reshape(80, 2)
    for k, (eye, iris) in enumerate(((eye_left, iris_left), (eye_right, iris_right))):
        idx = _EYES[k]
        out[idx, :2] = eye.reshape(71, 2)
        start = IRIS_CENTRES[k]
        out[start:start + 5, :2] = iris.reshape(5, 2)
        out[start:start + 5, 2] = out[idx[:_CONTOUR], 2].mean()
    return out
