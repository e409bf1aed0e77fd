"""``ar-relight calibrate-response``: a live UVC camera's inverse response
(``capture.device.calibrate_response``), written as recordings store responses.

The camera is a UVC webcam whose driver exposes manual exposure (V4L2 ``auto_exposure`` and
``exposure_time_absolute``; DirectShow/Media Foundation exposure), pointed at a static scene
with bright and dark parts."""

import sys

from ar_relight.capture import write_response
from ar_relight.capture.device import MAINS, calibrate_response, lock_white_balance, open_camera
from ar_relight.cli.args import check_outputs
from ar_relight.core.devices import DEVICE_INDEX, device_index


def add_parser(sub):
    cr = sub.add_parser("calibrate-response", help="a live UVC camera's response curve from "
                                                   "static exposure brackets")
    cr.add_argument("--camera", required=True, metavar="N",
                    help=f"{DEVICE_INDEX.help}, 0..{DEVICE_INDEX.hi}; the driver must allow "
                         "manual exposure")
    cr.add_argument("--out", required=True, help="response CSV to write (z,r,g,b)")
    cr.add_argument("--mains", type=int, choices=(50, 60),
                    help=f"mains frequency of the room's lamps, Hz (default {MAINS.default})")
    return cr


def run(args):
    index = device_index(args.camera, "camera")
    check_outputs(args.out)
    mains = MAINS.check(MAINS.default if args.mains is None else args.mains)
    where = f"camera {index}"
    cap = open_camera(index, where)
    try:
        refused = lock_white_balance(cap, where)
        if refused:
            print(refused, file=sys.stderr)
        response = calibrate_response(cap, where, mains)
    finally:
        cap.release()
    write_response(args.out, response)
    print(f"{where}: response from {len(response.info['times_s'])} exposures "
          f"{response.info['times_s'][0] * 1e3:.3g}..{response.info['times_s'][-1] * 1e3:.3g} "
          f"ms ({response.method}) → {args.out}")
    return 0
