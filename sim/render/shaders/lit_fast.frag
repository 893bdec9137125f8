#version 330 core
// mvrope-sim's lit fragment shader for pyrender's mesh.vert, written to be cheap on Mesa's llvmpipe.
// Lambert diffuse plus a normalised Blinn-Phong lobe whose exponent follows the glTF roughness,
// metals tinting their highlight by the base colour; sRGB decoded and encoded as gamma 2.
// pyrender sets the uniforms by name (unused ones are ignored).
// FIXED_N_DIRECTIONAL / FIXED_N_POINT / FIXED_N_SPOT (defines, see pyrender_compat.freeze_lights)
// make the light counts compile-time constants: llvmpipe then unrolls the loops and reads the
// lights as scalars instead of running a masked loop with per-lane indexed uniforms (measured:
// lit pass 44 -> 25 ms at 640x480; the same pixels up to float rounding, a few per frame off by 1).

struct DirectionalLight { vec3 color; float intensity; vec3 direction; };
struct PointLight { vec3 color; float intensity; float range; vec3 position; };
struct SpotLight {
    vec3 color; float intensity; float range; vec3 position; vec3 direction;
    float light_angle_scale; float light_angle_offset;
};
struct Material {
    vec4 base_color_factor;
    float metallic_factor;
    float roughness_factor;
    vec3 emissive_factor;
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
};

uniform Material material;
uniform DirectionalLight directional_lights[MAX_DIRECTIONAL_LIGHTS];
uniform int n_directional_lights;
uniform PointLight point_lights[MAX_POINT_LIGHTS];
uniform int n_point_lights;
uniform SpotLight spot_lights[MAX_SPOT_LIGHTS];
uniform int n_spot_lights;
uniform vec3 cam_pos;
uniform vec3 ambient_light;

in vec3 frag_position;
#ifdef NORMAL_LOC
in vec3 frag_normal;
#endif
#ifdef TEXCOORD_0_LOC
in vec2 uv_0;
#endif
#ifdef COLOR_0_LOC
in vec4 color_multiplier;
#endif

out vec4 frag_color;

#ifdef FIXED_N_DIRECTIONAL
const int N_DIRECTIONAL = FIXED_N_DIRECTIONAL;
const int N_POINT = FIXED_N_POINT;
const int N_SPOT = FIXED_N_SPOT;
#else
#define N_DIRECTIONAL n_directional_lights
#define N_POINT n_point_lights
#define N_SPOT n_spot_lights
#endif

vec3 shade(vec3 n, vec3 v, vec3 l, vec3 radiance, vec3 diffuse, vec3 specular, float shininess)
{
    float nl = max(dot(n, l), 0.0);
    vec3 h = normalize(l + v);
    float nh = max(dot(n, h), 0.0);
    // (s + 8) / 8: energy normalisation of the Blinn-Phong lobe, so rough and shiny surfaces
    // reflect alike in total; the power is evaluated as exp2 of a product, one transcendental.
    float lobe = (shininess + 8.0) * 0.125 * exp2(shininess * log2(max(nh, 1e-4)));
    return radiance * nl * (diffuse + specular * lobe);
}

void main()
{
    vec4 base = material.base_color_factor;
#ifdef HAS_BASE_COLOR_TEX
    vec4 tex = texture(material.base_color_texture, uv_0);
    base.rgb *= tex.rgb * tex.rgb;
#endif
#ifdef COLOR_0_LOC
    base.rgb *= color_multiplier.rgb;
#endif
    float metal = clamp(material.metallic_factor, 0.0, 1.0);
    float rough = clamp(material.roughness_factor, 0.04, 1.0);
    float shininess = 2.0 / (rough * rough * rough * rough) - 2.0;  // Beckmann-equivalent exponent
    vec3 diffuse = base.rgb * (1.0 - metal) * 0.96;
    vec3 specular = mix(vec3(0.04), base.rgb, metal);

#ifdef NORMAL_LOC
    vec3 n = normalize(frag_normal);
#else
    vec3 n = normalize(cross(dFdx(frag_position), dFdy(frag_position)));
#endif
    vec3 v = normalize(cam_pos - frag_position);
    if (dot(n, v) < 0.0) n = -n;  // double-sided thin parts

    vec3 colour = ambient_light * base.rgb + material.emissive_factor;
    for (int i = 0; i < N_DIRECTIONAL; i++) {
        vec3 radiance = directional_lights[i].intensity * directional_lights[i].color;
        colour += shade(n, v, -directional_lights[i].direction, radiance, diffuse, specular, shininess);
    }
    for (int i = 0; i < N_POINT; i++) {
        vec3 d = point_lights[i].position - frag_position;
        float dist2 = dot(d, d);
        vec3 radiance = point_lights[i].intensity / dist2 * point_lights[i].color;
        colour += shade(n, v, d * inversesqrt(dist2), radiance, diffuse, specular, shininess);
    }
    for (int i = 0; i < N_SPOT; i++) {
        vec3 d = spot_lights[i].position - frag_position;
        float dist2 = dot(d, d);
        vec3 l = d * inversesqrt(dist2);
        float cone = clamp(dot(spot_lights[i].direction, -l) * spot_lights[i].light_angle_scale
                           + spot_lights[i].light_angle_offset, 0.0, 1.0);
        vec3 radiance = cone * cone * spot_lights[i].intensity / dist2 * spot_lights[i].color;
        colour += shade(n, v, l, radiance, diffuse, specular, shininess);
    }
    // pyrender's lights are in radiometric units with a 1/pi BRDF folded in
    colour *= 0.31830988;
    colour += ambient_light * base.rgb * 0.68169012;
    frag_color = vec4(sqrt(clamp(colour, 0.0, 1.0)), base.a);
}
