"""Image headers are read and checked before any decoder runs (``core.image_header``), and
what decoders print is caught per read, on any thread (``core.native_output``): a header
claiming more pixels than fit is refused naming the file; a damaged JPEG is refused, not
read in part with grey; a clean file decoded beside a damaged one is read."""

import io
import os
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest
from PIL import Image

from ar_relight.core import image_header
from ar_relight.core.errors import InputError
from ar_relight.core.image_header import check_image_file, pillow_open, read_header
from ar_relight.core.imageio import read_image8, write_exr, write_hdr

SIZES = [(1, 1), (53, 37), (640, 480), (4097, 3)]


def _png_claiming(path, w, h):
    """A PNG whose header says w x h but which holds 100 bytes of pixels."""
    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(
            ">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2,
                                                                        0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(bytes(100))) + chunk(b"IEND", b""))
    return path


def _encoded(fmt, w, h, dtype=np.uint8):
    img = np.zeros((h, w, 3), dtype)
    if fmt in ("png", "jpg", "tif", "bmp", "ppm", "webp"):
        ok, buf = cv2.imencode("." + fmt, img)
        assert ok
        return buf.tobytes()
    out = io.BytesIO()
    Image.fromarray(img).save(out, {"gif": "GIF", "pjpg": "JPEG", "ptif": "TIFF"}[fmt],
                              progressive=fmt == "pjpg")
    return out.getvalue()


@pytest.mark.parametrize("fmt", ["png", "jpg", "pjpg", "tif", "ptif", "bmp", "ppm", "webp",
                                 "gif"])
@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_the_header_says_the_size_each_writer_wrote(fmt, size):
    if fmt == "webp" and max(size) > 16383:
        pytest.skip("WebP stores at most 16383 pixels a side")
    header = read_header(_encoded(fmt, *size))
    assert header is not None and (header.width, header.height) == size, header


@pytest.mark.parametrize("size", SIZES[:3], ids=lambda s: f"{s[0]}x{s[1]}")
def test_hdr_headers_say_the_size(tmp_path, size):
    rgb = np.zeros((size[1], size[0], 3), np.float32)
    write_exr(tmp_path / "a.exr", rgb)
    write_hdr(tmp_path / "a.hdr", rgb)
    for name in ("a.exr", "a.hdr"):
        header = check_image_file(tmp_path / name)
        assert (header.width, header.height, header.bytes_per_sample) == (*size, 4), name


def test_16_bit_samples_are_counted_twice():
    assert read_header(_encoded("png", 8, 8, np.uint16)).bytes_per_sample == 2
    assert read_header(_encoded("png", 8, 8)).bytes_per_sample == 1


def test_what_is_not_an_image_header_passes_to_its_decoder():
    for head in (b"", b"not an image", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff"):
        assert read_header(head) is None


def test_a_header_beyond_opencvs_pixel_limit_is_refused(tmp_path, monkeypatch):
    bomb = _png_claiming(tmp_path / "bomb.png", 20000, 20000)
    monkeypatch.setenv("CV_IO_MAX_IMAGE_PIXELS", str(10**8))
    with pytest.raises(InputError, match=r"20000x20000 pixels .*CV_IO_MAX_IMAGE_PIXELS") as e:
        check_image_file(bomb)
    assert e.value.what == str(bomb)
    with pytest.raises(InputError, match=r"bomb\.png: its PNG header says 20000x20000"):
        read_image8(bomb)


def test_a_header_beyond_the_memory_is_refused(tmp_path, monkeypatch):
    bomb = _png_claiming(tmp_path / "bomb.png", 20000, 20000)
    monkeypatch.setattr(image_header, "available_bytes", lambda: 2**30)
    with pytest.raises(InputError, match=r"decoding needs 3\.4 GiB, more than 80% of the "
                                         r"1\.0 GiB available"):
        check_image_file(bomb)
    assert check_image_file(_png_claiming(tmp_path / "ok.png", 2000, 2000)).width == 2000
    with pytest.raises(InputError, match="no pixels"):
        check_image_file(_png_claiming(tmp_path / "empty.png", 0, 10))


def test_pillows_own_guard_gives_way_to_this_one(tmp_path, monkeypatch):
    """400 M pixels is past Pillow's bomb limit (179 M) but fits: opened, not refused."""
    bomb = _png_claiming(tmp_path / "bomb.png", 20000, 20000)
    monkeypatch.setattr(image_header, "available_bytes", lambda: 2**40)
    with pillow_open(bomb) as img:
        assert img.size == (20000, 20000)


def _damaged_jpeg(path, seed):
    rng = np.random.default_rng(seed)
    _, buf = cv2.imencode(".jpg", rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
    data = buf.tobytes()
    path.write_bytes(data[:len(data) // 2] + data[-2:])  # the scan cut, the end marker kept
    return path


def test_a_damaged_jpeg_is_refused_not_read_with_grey(tmp_path):
    cut = _damaged_jpeg(tmp_path / "cut.jpg", 0)
    with pytest.raises(InputError, match=r"cut\.jpg: corrupt: the decoder says 'Corrupt JPEG "
                                         r"data"):
        read_image8(cut)


def test_damaged_and_clean_files_decoded_together_are_each_named_rightly(tmp_path):
    files = []
    for i in range(24):
        if i % 3 == 0:
            files.append(_damaged_jpeg(tmp_path / f"cut{i}.jpg", i))
        else:
            files.append(tmp_path / f"ok{i}.jpg")
            cv2.imwrite(str(files[-1]), np.full((64, 96, 3), 10 * i, np.uint8))
    before = os.fstat(2)

    def read(path):
        try:
            return read_image8(path).mean()
        except InputError as e:
            return e.what

    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(read, files))
    for path, result in zip(files, got, strict=True):
        if path.name.startswith("cut"):
            assert result == str(path)
        else:
            assert isinstance(result, float), (path, result)
    after = os.fstat(2)  # descriptor 2 is the process's stderr again
    assert (after.st_dev, after.st_ino) == (before.st_dev, before.st_ino)


def test_a_log_line_of_another_thread_during_a_read_reaches_stderr_once(capfd):
    """Descriptor 2 is caught while a read runs; this package's own log lines written
    meanwhile (another thread's warning) are passed on to the real stderr, once, and are not
    the read's; what the native library printed is the read's only."""
    from ar_relight.core.native_output import caught

    with caught() as outer:
        with caught() as inner:
            os.write(2, b"WARNING ar_relight.pipeline.x: the scale was kept\n")
            os.write(2, b"libfoo: broken data\n")
        os.write(2, b"libfoo: outer only\n")
    assert inner.lines == ["libfoo: broken data"] and inner.shared
    assert outer.lines == ["libfoo: broken data", "libfoo: outer only"]
    err = capfd.readouterr().err
    assert err.count("WARNING ar_relight.pipeline.x: the scale was kept") == 1
    assert "libfoo" not in err
