#version 330 core
// Interpolated per-vertex Lambert colour (see lambert.vert).
in vec4 shade;
out vec4 frag_color;

void main()
{
    frag_color = shade;
}
