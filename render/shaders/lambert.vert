#version 330 core
// mhvcsp's shading path: two-sided Lambert lighting per vertex (Gouraud), ambient plus
// directional lights, no specular, no shadows. Model matrices must be rigid (or uniformly
// scaled): normals are transformed by their rotation part.
struct Material {
    vec3 emissive_factor;
    vec4 base_color_factor;
    float metallic_factor;
    float roughness_factor;
};
struct DirectionalLight {
    vec3 direction;
    vec3 color;
    float intensity;
};

layout(location = 0) in vec3 position;
#ifdef NORMAL_LOC
layout(location = NORMAL_LOC) in vec3 normal;
#endif
#ifdef COLOR_0_LOC
layout(location = COLOR_0_LOC) in vec4 color_0;
#endif
layout(location = INST_M_LOC) in mat4 inst_m;

uniform mat4 M;
uniform mat4 V;
uniform mat4 P;
uniform Material material;
uniform DirectionalLight directional_lights[MAX_DIRECTIONAL_LIGHTS];
uniform int n_directional_lights;
uniform vec3 ambient_light;
uniform vec3 cam_pos;

out vec4 shade;

void main()
{
    mat4 model = M * inst_m;
    vec4 world = model * vec4(position, 1.0);
    gl_Position = P * V * world;
    vec4 base = material.base_color_factor;
#ifdef COLOR_0_LOC
    base *= color_0;
#endif
    vec3 c = ambient_light * base.rgb;
#ifdef NORMAL_LOC
    vec3 n = normalize(mat3(model) * normal);
    // captured meshes are open: light the side that faces the camera
    if (dot(n, cam_pos - world.xyz) < 0.0) {
        n = -n;
    }
    for (int i = 0; i < n_directional_lights; i++) {
        float d = max(dot(n, -directional_lights[i].direction), 0.0);
        c += base.rgb * directional_lights[i].color * (directional_lights[i].intensity * d);
    }
#endif
    shade = vec4(clamp(c, 0.0, 1.0), base.a);
}
