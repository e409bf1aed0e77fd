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
# Normal mapping (core.normal_map's convention; its NumPy references NormalMap.normals and
# diffuse_ratio): compiled into MESH_TEX and MESH_GLOSS by with_normal_map, which defines
# NORMAL_MAP. The texture holds the decoded tangent-space vectors (2 texel - 1); u_sh the
# map's 9-term irradiance (core.normal_map.sh_irradiance), u_sh_floor the least geometric
# irradiance the diffuse ratio divides by.
NORMAL_GLSL = """
#ifdef NORMAL_MAP
uniform sampler2D u_normal_map;
uniform float u_nm_scale;
uniform vec3 u_sh[9];
uniform float u_sh_floor;
float sh_e(vec3 n) {
    vec3 e = 0.2820948 * u_sh[0] + 0.4886025 * (n.y * u_sh[1] + n.z * u_sh[2] + n.x * u_sh[3])
           + 1.0925484 * (n.x * n.y * u_sh[4] + n.y * n.z * u_sh[5] + n.x * n.z * u_sh[7])
           + 0.3153916 * (3.0 * n.z * n.z - 1.0) * u_sh[6]
           + 0.5462742 * (n.x * n.x - n.y * n.y) * u_sh[8];
    return (e.r + e.g + e.b) / 3.0;
}
vec3 mapped_normal(vec2 uv, vec3 n, vec4 t) {
    vec3 tt = t.xyz - n * dot(t.xyz, n);
    tt = tt / max(length(tt), 1e-12);
    vec3 b = cross(n, tt) * t.w;
    vec3 m = texture(u_normal_map, uv).xyz;
    m.xy *= u_nm_scale;
    return normalize(tt * m.x + b * m.y + n * m.z);
}
float diffuse_ratio(vec3 p, vec3 n) { return max(sh_e(p), 0.0) / max(sh_e(n), u_sh_floor); }
#endif
"""


def with_normal_map(source):
    """A program's source with ``NORMAL_MAP`` defined (after its ``#version`` line)."""
    first, rest = source.lstrip("\n").split("\n", 1)
    return f"{first}\n#define NORMAL_MAP 1\n{rest}"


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
#ifdef NORMAL_MAP
in vec3 in_normal;
in vec4 in_tangent;
out vec3 v_normal;
out vec4 v_tangent;
#endif
void main() {
    v_rad = in_rad;
    v_uv = vec2(in_uv.x, 1.0 - in_uv.y);
#ifdef NORMAL_MAP
    v_normal = in_normal;
    v_tangent = in_tangent;
#endif
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
"""
MESH_TEX_FS = "#version 330\n" + NORMAL_GLSL + """
uniform sampler2D u_albedo;
in vec3 v_rad;
in vec2 v_uv;
#ifdef NORMAL_MAP
in vec3 v_normal;
in vec4 v_tangent;
#endif
layout(location = 0) out vec4 o_color;
void main() {
    float ratio = 1.0;
#ifdef NORMAL_MAP
    vec3 ng = normalize(v_normal);
    if (!gl_FrontFacing) ng = -ng;
    ratio = diffuse_ratio(mapped_normal(v_uv, ng, v_tangent), ng);
#endif
    // Two lookups along the longer axis of the pixel's footprint in the texture, each
    // filtered over half of it: an oblique view is not blurred over its longer axis as one
    // trilinear lookup blurs it (llvmpipe's anisotropic filtering is not exact).
    vec2 dx = dFdx(v_uv), dy = dFdy(v_uv);
    bool along_x = dot(dx, dx) >= dot(dy, dy);
    vec2 major = 0.25 * (along_x ? dx : dy);
    vec2 gx = along_x ? 0.5 * dx : dx, gy = along_x ? dy : 0.5 * dy;
    vec3 t = textureGrad(u_albedo, v_uv - major, gx, gy).rgb
           + textureGrad(u_albedo, v_uv + major, gx, gy).rgb;
    o_color = vec4(0.5 * t * v_rad * ratio, 1.0);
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

# The supersampling grid's box filter (render.gl_objects.Target): each output pixel the
# mean of its u_s × u_s grid texels, drawn with IMAGE_VS over the resolved rectangle.
GRID_RESOLVE_FS = """
#version 330
uniform sampler2D u_grid;
uniform int u_s;
out vec4 o_color;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy) * u_s;
    vec4 sum = vec4(0.0);
    for (int j = 0; j < u_s; ++j)
        for (int i = 0; i < u_s; ++i)
            sum += texelFetch(u_grid, p + ivec2(i, j), 0);
    o_color = sum / float(u_s * u_s);
}
"""

# Equirectangular directions and lookups, as core.equirect has them: u = atan2(y, x) / 2π
# (mod 1), v = acos(z) / π, texture row 0 the zenith (t = v).
EQUIRECT_GLSL = """
const float PI = 3.14159265358979;
vec3 equirect_dir(vec2 uv) {
    float phi = 2.0 * PI * uv.x, th = PI * uv.y;
    return vec3(sin(th) * cos(phi), sin(th) * sin(phi), cos(th));
}
vec2 equirect_uv(vec3 d) {
    return vec2(fract(atan(d.y, d.x) / (2.0 * PI)), acos(clamp(d.z, -1.0, 1.0)) / PI);
}
"""
# The levels of the specular chain (render.specular), drawn in one pass into an atlas of
# PREFILTER_ATLAS_WIDTH columns: level k's texels in order (row by row of the level) from its
# first row u_first_row[k] on (-1: not drawn), so that every level spreads over the atlas's
# tiles and threads. Each texel is the map prefiltered along its direction (render.brdf's P)
# by GGX importance sampling — Hammersley's points, u_samples[k] of them
# (render.specular.level_samples) — each sample read from the map's
# mipmap level whose texel matches the sample's solid angle (Colbert & Křivánek 2007's
# filtered importance sampling), lod bias +0.5; level 0 is the map itself at that level's size.
PREFILTER_ATLAS_WIDTH = 128
PREFILTER_FS = "#version 330\n" + EQUIRECT_GLSL + """
uniform sampler2D u_env;
uniform vec2 u_env_size;      // the map's level 0
uniform int u_first_row[6];   // each level's first atlas row, -1 where it is not drawn
uniform int u_levels;         // the chain's levels (at most 6)
uniform int u_width0;         // level 0's width
uniform int u_samples[6];     // samples a texel at each level
out vec3 o_color;
float radical_inverse(uint b) {
    b = (b << 16u) | (b >> 16u);
    b = ((b & 0x55555555u) << 1u) | ((b & 0xAAAAAAAAu) >> 1u);
    b = ((b & 0x33333333u) << 2u) | ((b & 0xCCCCCCCCu) >> 2u);
    b = ((b & 0x0F0F0F0Fu) << 4u) | ((b & 0xF0F0F0F0u) >> 4u);
    b = ((b & 0x00FF00FFu) << 8u) | ((b & 0xFF00FF00u) >> 8u);
    return float(b) * 2.3283064365386963e-10;
}
void main() {
    int x = int(gl_FragCoord.x), y = int(gl_FragCoord.y);
    int k = -1;
    for (int j = 0; j < u_levels; ++j)
        if (u_first_row[j] >= 0 && y >= u_first_row[j]) k = j;
    o_color = vec3(0.0);
    if (k < 0) return;
    int w = max(u_width0 >> k, 1), h = max(w / 2, 1);
    int t = (y - u_first_row[k]) * """ + str(PREFILTER_ATLAS_WIDTH) + """ + x;
    if (t >= w * h) return;
    vec2 size = vec2(w, h);
    vec2 uv = (vec2(t % w, t / w) + 0.5) / size;
    vec3 n = equirect_dir(uv);
    if (k == 0) {
        o_color = textureLod(u_env, uv, max(0.0, log2(u_env_size.x / size.x))).rgb;
        return;
    }
    float rough = float(k) / float(u_levels - 1);
    float alpha = rough * rough;
    int samples = u_samples[k];
    vec3 up = abs(n.z) < 0.999 ? vec3(0.0, 0.0, 1.0) : vec3(1.0, 0.0, 0.0);
    vec3 tt = normalize(cross(up, n)), b = cross(n, tt);
    float a2 = alpha * alpha;
    float texel = (2.0 * PI / u_env_size.x) * (PI / u_env_size.y);
    vec3 sum = vec3(0.0);
    float weight = 0.0;
    for (int i = 0; i < samples; ++i) {
        vec2 xi = vec2(float(i) / float(samples), radical_inverse(uint(i)));
        float c = sqrt((1.0 - xi.x) / (1.0 + (a2 - 1.0) * xi.x));
        float s = sqrt(max(0.0, 1.0 - c * c)), phi = 2.0 * PI * xi.y;
        vec3 hh = s * cos(phi) * tt + s * sin(phi) * b + c * n;
        vec3 l = 2.0 * dot(n, hh) * hh - n;
        float nl = dot(n, l);
        if (nl <= 0.0) continue;
        float d = a2 / (PI * pow(c * c * (a2 - 1.0) + 1.0, 2.0));
        float omega_s = 4.0 / (float(samples) * d);              // 1 / (N pdf), pdf = D / 4
        float omega_p = texel * max(sqrt(max(0.0, 1.0 - l.z * l.z)), 1e-3);
        float lod = max(0.0, 0.5 * log2(omega_s / omega_p) + 0.5);
        sum += textureLod(u_env, equirect_uv(l), lod).rgb * nl;
        weight += nl;
    }
    o_color = sum / max(weight, 1e-12);
}
"""
# The base colour's lookup (see MESH_TEX_FS): two lookups along the longer axis of the pixel's
# footprint in the texture.
TEXEL_GLSL = """
vec3 base_texel(sampler2D tex, vec2 uv) {
    vec2 dx = dFdx(uv), dy = dFdy(uv);
    bool along_x = dot(dx, dx) >= dot(dy, dy);
    vec2 major = 0.25 * (along_x ? dx : dy);
    vec2 gx = along_x ? 0.5 * dx : dx, gy = along_x ? dy : 0.5 * dy;
    return 0.5 * (textureGrad(tex, uv - major, gx, gy).rgb
                  + textureGrad(tex, uv + major, gx, gy).rgb);
}
"""
# GLOSS_SOURCES: the most split-off sources the glossy program shades, their visibility
# interpolated as GLOSS_SOURCES / 4 vec4 varyings (every varying costs each pixel).
GLOSS_SOURCES = 8
# A glossy object (render.brdf's convention; shade_reference is this shader in NumPy): the
# per-vertex diffuse light (over π) times the base colour, times 1 - metallic and 1 - E, plus
# the prefiltered rest along the mirror direction times E = F0 A + B and the specular
# occlusion, plus each split-off source by the BRDF times the vertex's visibility of it
# (render.specular).
MESH_GLOSS_VS = """
#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
in vec3 in_rad;
in vec2 in_uv;
in vec3 in_normal;
in vec3 in_base;
in float in_so;
in vec4 in_vis0, in_vis1;
#ifdef NORMAL_MAP
in vec4 in_tangent;
out vec4 v_tangent;
#endif
out vec3 v_rad;
out vec2 v_uv;
out vec3 v_normal;
out vec3 v_pos;
out vec3 v_base;
out float v_so;
out vec4 v_vis[2];   // each source's visibility from the vertex (4 a vec4)
void main() {
    v_base = in_base;
    v_so = in_so;
    v_rad = in_rad;
    v_uv = vec2(in_uv.x, 1.0 - in_uv.y);
    v_normal = in_normal;
    v_pos = in_pos;
    v_vis[0] = in_vis0;
    v_vis[1] = in_vis1;
#ifdef NORMAL_MAP
    v_tangent = in_tangent;
#endif
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
"""
MESH_GLOSS_FS = "#version 330\n" + EQUIRECT_GLSL + TEXEL_GLSL + NORMAL_GLSL + """
uniform sampler2D u_albedo;
uniform sampler2D u_mr;
uniform sampler2D u_spec;
uniform sampler2D u_table;
uniform vec3 u_eye;
uniform float u_metallic;
uniform float u_roughness;
uniform float u_levels;
uniform int u_src_n;
uniform vec4 u_src_dir[8];   // direction, and the GGX width² its pixel's extent adds
uniform vec3 u_src_pow[8];   // radiance × sr
in vec3 v_rad;
in vec2 v_uv;
in vec3 v_normal;
in vec3 v_pos;
in vec3 v_base;
in float v_so;
in vec4 v_vis[2];
#ifdef NORMAL_MAP
in vec4 v_tangent;
#endif
layout(location = 0) out vec4 o_color;
void main() {
    vec3 base = base_texel(u_albedo, v_uv) * v_base;
    vec2 rm = texture(u_mr, v_uv).rg;
    float rough = clamp(u_roughness * rm.x, 0.0, 1.0);
    float metal = clamp(u_metallic * rm.y, 0.0, 1.0);
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    float ratio = 1.0;
#ifdef NORMAL_MAP
    vec3 ng = n;
    n = mapped_normal(v_uv, ng, v_tangent);
    ratio = diffuse_ratio(n, ng);
#endif
    vec3 v = normalize(u_eye - v_pos);
    float nv = clamp(dot(n, v), 1e-4, 1.0);
    vec3 r = 2.0 * nv * n - v;
    vec2 ab = texture(u_table, vec2(nv, rough)).rg;
    vec3 f0 = mix(vec3(0.04), base, metal);
    vec3 e = f0 * ab.x + ab.y;
    float so = clamp(v_so, 0.0, 1.0);
    vec3 spec = textureLod(u_spec, equirect_uv(r), rough * (u_levels - 1.0)).rgb * e * so;
    float a = rough * rough;
    for (int i = 0; i < u_src_n; ++i) {   // the split-off sources, by the BRDF itself
        vec3 l = u_src_dir[i].xyz;
        float nl = dot(n, l);
        float seen = v_vis[i >> 2][i & 3];
        if (nl <= 0.0 || seen <= 0.0) continue;
        vec3 h = normalize(l + v);
        float nh = max(dot(n, h), 0.0), vh = max(dot(v, h), 0.0);
        float a2 = a * a + u_src_dir[i].w;
        float dd = nh * nh * (a2 - 1.0) + 1.0;
        float d = a2 / (PI * dd * dd);
        float vis = 0.5 / (nl * sqrt(nv * nv * (1.0 - a2) + a2)
                           + nv * sqrt(nl * nl * (1.0 - a2) + a2));
        vec3 f = f0 + (1.0 - f0) * pow(1.0 - vh, 5.0);
        spec += d * vis * f * nl * seen * u_src_pow[i];
    }
    o_color = vec4(v_rad * ratio * base * (1.0 - metal) * (1.0 - e) + spec, 1.0);
}
"""
