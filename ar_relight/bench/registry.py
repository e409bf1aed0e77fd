"""The benchmarks by name, and the dispatcher whose error lists the valid names."""

from ar_relight.core.errors import InputError


def _precompute(out_dir, args):
    from ar_relight.bench import precompute

    return precompute.run(out_dir, repeats=args.repeat, res=args.res,
                          shared_data=args.shared_data, quick=args.quick)


def _capture(out_dir, args):
    from ar_relight.bench import capture

    return capture.run(out_dir, repeats=args.repeat, quick=args.quick)


def _accuracy(out_dir, args):
    from ar_relight.bench import accuracy

    return accuracy.run(out_dir, repeats=args.repeat, quick=args.quick,
                        shared_data=args.shared_data)


def _relight(out_dir, args):
    from ar_relight.bench import relight

    return relight.run(out_dir, quick=args.quick)


def _replay(out_dir, args):
    from ar_relight.bench import replay

    return replay.run(out_dir, repeats=args.repeat, quick=args.quick)


def _live(out_dir, args):
    from ar_relight.bench import live

    return live.run(out_dir, repeats=args.repeat, quick=args.quick)


def _follow(out_dir, args):
    from ar_relight.bench import follow

    return follow.run(out_dir, repeats=args.repeat, quick=args.quick)


def _probes(out_dir, args):
    from ar_relight.bench import probes

    return probes.run(out_dir, repeats=args.repeat, quick=args.quick,
                      shared_data=args.shared_data)


def _probe_live(out_dir, args):
    from ar_relight.bench import probe_live

    return probe_live.run(out_dir, repeats=args.repeat, quick=args.quick)


def _probe_pose(out_dir, args):
    from ar_relight.bench import probe_pose

    return probe_pose.run(out_dir, repeats=args.repeat, quick=args.quick)


def _composite(out_dir, args):
    from ar_relight.bench import composite

    recordings = tuple(args.recording) if args.recording else composite.RECORDINGS
    return composite.run(out_dir, repeats=args.repeat, quick=args.quick, recordings=recordings,
                         given=bool(args.recording))


def _texture(out_dir, args):
    from ar_relight.bench import texture

    return texture.run(out_dir, repeats=args.repeat, quick=args.quick,
                       shared_data=args.shared_data)


def _gloss(out_dir, args):
    from ar_relight.bench import gloss

    return gloss.run(out_dir, repeats=args.repeat, quick=args.quick)


def _normal_map(out_dir, args):
    from ar_relight.bench import normal_map

    return normal_map.run(out_dir, repeats=args.repeat, quick=args.quick)


def _view(out_dir, args):
    from ar_relight.bench import view

    return view.run(out_dir, repeats=args.repeat, quick=args.quick,
                    shared_data=args.shared_data)


BENCHMARKS = {"precompute": _precompute, "capture": _capture, "accuracy": _accuracy,
              "relight": _relight, "replay": _replay,
              "live": _live, "follow": _follow, "probes": _probes,
              "probe-live": _probe_live, "probe-pose": _probe_pose,
              "composite": _composite, "texture": _texture, "gloss": _gloss,
              "normal-map": _normal_map, "view": _view}


# The benchmarks that read ``--recording`` (another recording than the bundled ones).
READS_RECORDING = ("composite",)


def run_benchmark(name, out_dir, args):
    if name not in BENCHMARKS:
        raise InputError("bench", f"unknown benchmark {name!r}; valid names: "
                                  f"{', '.join(BENCHMARKS)}")
    if getattr(args, "recording", None) and name not in READS_RECORDING:
        raise InputError("--recording", f"read by bench {', '.join(READS_RECORDING)} only, "
                                        f"not by bench {name}")
    return BENCHMARKS[name](out_dir, args)
