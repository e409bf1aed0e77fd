"""The probe camera on its scanning bracket: yaw steps x pitch rows, bracketed exposures."""


from ar_relight.core.equirect import sample_bilinear
from ar_relight.world.geometry import pixel_rays, rig_rotation


def rig_angles(yaw_steps, pitch_deg):
    """(yaw_deg, pitch_deg) of every view, row by row; alternate rows offset by half a step
    so that the views of neighbouring rows interleave."""
    views = []
    for r, pitch in enumerate(pitch_deg):
        offset = 0.5 * (r % 2) * 360.0 / yaw_steps
        views += [((offset + k * 360.0 / yaw_steps) % 360.0, float(pitch))
                  for k in range(yaw_steps)]
    return views


def view_radiance(env, camera, yaw_deg, pitch_deg, supersample=2, rays=None, table=None,
                  eye=None):
    """Radiance reaching each pixel of one probe view: (H, W, 3) float32, relative units.

    The mean over ``supersample``^2 sub-pixel rays through the camera's true lens model
    (intrinsics and distortion), each a bilinear lookup of the environment map (the room
    seen from ``eye``) or, with ``table`` (a :class:`~ar_relight.world.tabletop.TableTop`)
    and ``eye`` (3,) metres above the table, the table and board where a ray meets them.
    ``rays`` (from :func:`pixel_rays` with the same ``supersample``) saves recomputing the
    lens.
    """
    if rays is None:
        rays = pixel_rays(camera.K, camera.dist, camera.width, camera.height, supersample)
    d = rays @ rig_rotation(yaw_deg, pitch_deg).T
    rad = sample_bilinear(env, d)
    if table is not None and eye is not None:
        flat = d.reshape(-1, 3)
        hit, p = table.hit(eye, flat)
        if hit.any():
            rad = rad.reshape(-1, 3)
            rad[hit] = table.radiance(p[hit])
            rad = rad.reshape(d.shape)
    s = supersample
    return rad.reshape(camera.height, s, camera.width, s, 3).mean(axis=(1, 3))


def bracketed_views(config, table, env, eye, rng, turn_deg=0.0, rays=None):
    """The probe's rig views from ``eye`` (3,) metres, each bracketed through its sensor:
    yields (yaw_deg, pitch_deg, [(H, W, 3) uint8 per exposure]) for every view of
    ``config``'s rig (``probe_yaw_steps`` x ``probe_pitch_deg``, ``probe_exposures_s``), the
    room ``env`` (H, 2H, 3) float32 and ``table`` (TableTop) as :func:`view_radiance` sees
    them, the noise drawn from ``rng``. ``turn_deg`` turns the rig about +Z against the board
    while its angles are reported as they were (a rig not square to the board)."""
    cam = config.probe_camera
    if rays is None:
        rays = pixel_rays(cam.K, cam.dist, cam.width, cam.height, 1)
    for yaw, pitch in rig_angles(config.probe_yaw_steps, config.probe_pitch_deg):
        rad = view_radiance(env, cam, yaw + turn_deg, pitch, 1, rays, table, eye)
        yield yaw, pitch, [cam.sensor.expose(rad, t, rng) for t in config.probe_exposures_s]
