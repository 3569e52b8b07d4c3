"""Readers of the runner's plain-text outputs shared by the read-back checks
(tests/vtk_readback.py, tests/png_readback.py): the standard library only."""


def resolved(path):
    """scene.resolved.ini: {"section.key": "value"} (the comments dropped)."""
    out, section = {}, ""
    with open(path) as f:
        for line in f:
            line = line.split("#")[0].strip()
            if line.startswith("["):
                section = line[1:-1]
            elif "=" in line:
                k, v = line.split("=", 1)
                out[f"{section}.{k.strip()}"] = v.strip()
    return out
