"""The relight stage: per-vertex radiance from precomputed transfer and the lighting, by the
paper's grid method, exactly per vertex, or by the classic peers (SH PRT, Ng 2003); the
independent ground truth; the result file."""

from ar_relight.relight.methods import METHODS, make_relighter
from ar_relight.relight.ng2003 import NgPRT
from ar_relight.relight.paper import DEFAULT_CAP_DEG, ExactRelighter, GridRelighter
from ar_relight.relight.result import read_result, write_result
from ar_relight.relight.sh import SHPRT

__all__ = ["DEFAULT_CAP_DEG", "METHODS", "SHPRT", "ExactRelighter", "GridRelighter", "NgPRT",
           "make_relighter", "read_result", "write_result"]
