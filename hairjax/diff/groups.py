"""The parameter groups ``hairjax fit --params`` names, and the ``Params`` fields of each (no
jax here: the CLI's parser reads it)."""

GROUPS = {
    "colour": ("color",),
    "strand_colour": ("strand_color",),
    "shading": ("ambient", "diffuse", "specular", "shininess"),
    "light": ("light_vec",),
    "intensity": ("light_intensity",),
    "radius": ("radius_factor",),
    "strand_radius": ("strand_radius",),
    "points": ("points",),
}
