"""The renderer's GLSL 3.30 programs: the object (per-vertex radiance, or per-vertex light
times a texel), the shadow plane
(per-vertex shadow ratio, written as darkening ``1 - ratio``) and the full-viewport image of
:meth:`~ar_relight.render.renderer.Renderer.show`."""

MESH_VS = """
#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
in vec3 in_rad;
// Interpolated at the pixel centre, also on edge pixels (extrapolated there by under a pixel):
// llvmpipe's centroid interpolation was measured 1.7e-4 off on constant values.
out vec3 v_rad;
void main() {
    v_rad = in_rad;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
"""
MESH_FS = """
#version 330
in vec3 v_rad;
layout(location = 0) out vec4 o_color;
void main() { o_color = vec4(v_rad, 1.0); }
"""
# A textured object: the per-vertex light (radiance over albedo) times the pixel's texel
# (linear reflectance; u right, v up the image, row 0 the texture's first row: t = 1 - v).
MESH_TEX_VS = """
#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
in vec3 in_rad;
in vec2 in_uv;
out vec3 v_rad;
out vec2 v_uv;
void main() {
    v_rad = in_rad;
    v_uv = vec2(in_uv.x, 1.0 - in_uv.y);
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
"""
MESH_TEX_FS = """
#version 330
uniform sampler2D u_albedo;
in vec3 v_rad;
in vec2 v_uv;
layout(location = 0) out vec4 o_color;
void main() {
    // Two lookups along the longer axis of the pixel's footprint in the texture, each
    // filtered over half of it: an oblique view is not blurred over its longer axis as one
    // trilinear lookup blurs it (llvmpipe's anisotropic filtering is not exact).
    vec2 dx = dFdx(v_uv), dy = dFdy(v_uv);
    bool along_x = dot(dx, dx) >= dot(dy, dy);
    vec2 major = 0.25 * (along_x ? dx : dy);
    vec2 gx = along_x ? 0.5 * dx : dx, gy = along_x ? dy : 0.5 * dy;
    vec3 t = textureGrad(u_albedo, v_uv - major, gx, gy).rgb
           + textureGrad(u_albedo, v_uv + major, gx, gy).rgb;
    o_color = vec4(0.5 * t * v_rad, 1.0);
}
"""
PLANE_VS = """
#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
in float in_ratio;
out float v_dark;
void main() {
    v_dark = 1.0 - in_ratio;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
"""
PLANE_FS = """
#version 330
in float v_dark;
layout(location = 0) out float o_dark;
void main() { o_dark = v_dark; }
"""
# One triangle covering the viewport, for show(): no vertex buffer needed.
IMAGE_VS = """
#version 330
void main() {
    vec2 p = vec2((gl_VertexID << 1) & 2, gl_VertexID & 2);
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
"""
IMAGE_FS = """
#version 330
uniform sampler2D u_image;
uniform vec2 u_size;
out vec4 o_color;
void main() {
    // Texture row 0 is image row 0 (the top): flip y so the window shows it upright.
    vec2 uv = gl_FragCoord.xy / u_size;
    o_color = texture(u_image, vec2(uv.x, 1.0 - uv.y));
}
"""
