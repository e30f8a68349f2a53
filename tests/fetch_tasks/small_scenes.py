"""Small scenario files for tests of the interface rather than of the scene."""

SMALL = """base: nominal
name: nominal_small
navcam: {width: 160, height: 120}
wrist_camera: {width: 96, height: 72}
"""


TINY = SMALL.replace("name: nominal_small", """name: nominal_tiny
terrain: {x_range_m: [-0.5, 2.5], y_range_m: [-1.0, 1.0], texture_px: 256,
          detail_texture_px: 0}
rocks: {density_per_m2: 0.5}
render: {shadow_size: 256, msaa_samples: 0}""")
"""Small images on a small, plain scene: for what checks the interface, not the scene
(``check_env`` takes 2.5 s on it against 26 s on ``SMALL``)."""


def write_scenario(folder, text: str) -> str:
    """Writes the scenario ``text`` into ``folder`` as ``<its name>.yaml``; returns the path."""
    name = next(line.split(":", 1)[1].strip() for line in text.splitlines()
                if line.startswith("name:"))
    path = folder / f"{name}.yaml"
    path.write_text(text)
    return str(path)
