"""``ar-relight relight``: the per-vertex result file, as a user would check it."""

import os
import subprocess
import sys

import numpy as np
import pytest

from ar_relight.prt.mesh import load_mesh
from ar_relight.relight.result import read_result

from conftest import RECORDING, ROOT

ENV = RECORDING / "truth" / "env_lamp_left.exr"


def run(*args, cache):
    env = {**os.environ, "AR_RELIGHT_CACHE": str(cache)}
    return subprocess.run([sys.executable, "-m", "ar_relight", "relight", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, env=env)


@pytest.mark.parametrize("method", ["paper", "sh", "ng2003"])
def test_result_file_is_the_cleaned_mesh_and_its_radiance(tmp_path, method):
    out = tmp_path / "r.npz"
    r = run("sphere_cluster", str(ENV), "--out", str(out), "--method", method,
            cache=tmp_path / "cache")
    assert r.returncode == 0, r.stderr
    with np.load(out, allow_pickle=False) as z:  # no pickles anywhere in the file
        assert {"vertices", "normals", "radiance", "albedo", "meta"} <= set(z.files)
    arrays, meta = read_result(out)
    mesh = load_mesh("sphere_cluster")
    np.testing.assert_array_equal(arrays["vertices"], mesh.vertices)
    np.testing.assert_array_equal(arrays["normals"], mesh.normals)
    rad = arrays["radiance"]
    assert rad.dtype == np.float32 and rad.shape == (len(mesh.vertices), 3)
    assert np.all(np.isfinite(rad))
    assert meta["method"] == method and meta["env_size"] == [256, 512]
    # The room is lit: the median vertex is clearly above black, and albedo is in the result
    # (a vertex's channels are in the ratio of the albedo under this nearly white light).
    lum = rad @ [0.2126, 0.7152, 0.0722]
    assert np.median(lum) > 0.05
    if method == "paper":
        assert rad.min() >= 0


def test_user_errors_are_one_line(tmp_path):
    cache = tmp_path / "cache"
    for args, words in [
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--method", "nope"),
         ("--method", "nope", "paper", "exact", "sh", "ng2003")),
        (("sphere_cluster", str(tmp_path / "no.exr"), "--out", "x.npz"), ("no.exr",)),
        (("sphere_cluster", str(ENV), "--out", "x.txt"), ("--out", ".npz")),
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--method", "sh", "--light-coeffs",
          "10"), ("--light-coeffs", "square")),
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--method", "sh", "--light-coeffs",
          "-1"), ("--light-coeffs", "-1")),
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--method", "ng2003", "--light-coeffs",
          "1000000000"), ("--light-coeffs", "1000000000", "6144")),
        # A setting of another method is refused, naming what this one takes.
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--method", "sh", "--grid", "8"),
         ("--grid", "method sh", "--light-coeffs")),
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--cap-deg", "nan"),
         ("--cap-deg", "nan")),
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--subsamples", "9"),
         ("--subsamples", "9")),
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--grid", "1"), ("--grid", "1")),
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--sources", "-1"), ("--sources", "-1")),
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--cap-deg", "95"), ("--cap-deg", "95")),
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--light-coeffs", "0"),
         ("--light-coeffs", "0")),
        (("sphere_cluster", str(ENV), "--out", "x.npz", "--light-coeffs", "4097"),
         ("--light-coeffs", "4096")),
        (("nothing_here", str(ENV), "--out", "x.npz"), ("nothing_here",)),
    ]:
        r = run(*args, cache=cache)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
        for w in words:
            assert w in lines[0], (w, lines[0])
    assert not (tmp_path / "x.npz").exists()
