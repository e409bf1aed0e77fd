"""``ar-relight board``: a marker board to print at true size (PNG or PDF)."""

from ar_relight.cli.args import add_param, parse_board
from ar_relight.core.board import DEFAULT_BOARD
from ar_relight.tracking.printable import DPI, MARGIN_MM, check_board_path, write_board


def add_parser(sub):
    bd = sub.add_parser("board", help="a marker board to print at true size (PNG or PDF)")
    bd.add_argument("--board", help="KIND:DICTIONARY:NXxNY:SQUARE_M:MARKER_M, e.g. OpenCV's "
                                    "tutorial board charuco:DICT_6X6_250:5x7:0.04:0.02; for a "
                                    "grid SQUARE_M is the marker pitch, marker side plus "
                                    f"separation (default: the board live tracks, "
                                    f"{DEFAULT_BOARD.spec})")
    bd.add_argument("--out", required=True, help="file to write: .png (its DPI stated) or .pdf "
                                                 "(page of the board and margins)")
    add_param(bd, DPI, given_only=False)
    add_param(bd, MARGIN_MM, given_only=False)
    return bd


def run(args):
    board = DEFAULT_BOARD if args.board is None else parse_board(args.board)
    check_board_path(args.out)  # .png or .pdf, writable: before the board is drawn
    info = write_board(args.out, board, args.dpi, args.margin_mm)
    print(f"board {board.spec}: {info.board_mm[0]:.1f} x {info.board_mm[1]:.1f} mm on a "
          f"{info.page_mm[0]:.1f} x {info.page_mm[1]:.1f} mm page at {info.dpi} dpi "
          f"({info.pixels[0]}x{info.pixels[1]} px); print at actual size → {args.out}")
    return 0
