#version 330 core
// Floor and walls of the domain box, in world space.
in vec3 in_position;
in vec3 in_normal;   // points into the box
in float in_kind;    // 0 = floor, 1 = wall
uniform mat4 view;
uniform mat4 proj;
out vec3 v_world;
out vec3 v_normal;
out float v_kind;
out float v_eye_depth;

void main() {
    vec4 eye = view * vec4(in_position, 1.0);
    v_world = in_position;
    v_normal = in_normal;
    v_kind = in_kind;
    v_eye_depth = -eye.z;
    gl_Position = proj * eye;
}
