#!/usr/bin/python3
"""The runner's PNG renders read back by an independent decoder, Pillow
(Debian's python3-pil), not by the tests' own: every png/side_N.png and
png/top_N.png of DIR must pass Pillow's verify() (chunk CRCs, the zlib
stream) and decode fully, be 8-bit RGB of [output] png_width pixels across,
have the white header band the renderer draws above the picture (its first
row), and show each group that the frame's agents_N.vtp holds in that
group's colour (the paper's: blue HET, red AOB, green NOB, grey EPS, cyan
inert), in the top view, where nothing but other agents hides an agent.

Usage: tests/png_readback.py DIR   (exit 0 when every check holds)
"""
import os
import re
import sys

from PIL import Image

from runner_outputs import resolved

# group number -> (name, test of a pixel's colour); the renderer shades each
# group's base colour, so the tests are on the channels' order, not values
COLOUR = {
    0: ("HET (blue)", lambda r, g, b: b > 90 and b > r + 50 and b > g + 30),
    1: ("AOB (red)", lambda r, g, b: r > 90 and r > g + 50 and r > b + 50),
    2: ("NOB (green)", lambda r, g, b: g > 90 and g > r + 40 and g > b + 40),
    3: ("EPS (grey)", lambda r, g, b: max(r, g, b) - min(r, g, b) < 20 and 60 < r < 230),
    4: ("inert (cyan)", lambda r, g, b: g > 90 and b > 90 and g > r + 40 and b > r + 40),
}


def fail(msg):
    print(f"png_readback: FAIL: {msg}")
    sys.exit(1)


def groups_in(vtp):
    """The group numbers of a frame's agents, from its .vtp (the runner's
    ASCII DataArray "group")."""
    text = open(vtp).read()
    m = re.search(r'Name="group"[^>]*>([^<]*)<', text)
    if not m:
        fail(f"{vtp}: no group array")
    return {int(v) for v in m.group(1).split()}


def main():
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    d = sys.argv[1]
    width = int(resolved(os.path.join(d, "scene.resolved.ini"))["output.png_width"])
    pngs = sorted(f for f in os.listdir(os.path.join(d, "png")) if f.endswith(".png"))
    if not pngs:
        fail(f"{d}/png holds no PNG")
    for name in pngs:
        path = os.path.join(d, "png", name)
        try:
            with Image.open(path) as im:
                im.verify()  # chunk CRCs and structure
            im = Image.open(path)
            im.load()  # the whole zlib stream and every filter byte
        except Exception as e:  # Pillow reports a bad file by raising
            fail(f"{name}: Pillow cannot decode it: {e}")
        with im:
            if im.mode != "RGB" or im.width != width:
                fail(f"{name}: {im.mode} {im.width} x {im.height}, want RGB {width} across")
            px = im.load()
            if any(px[x, 0] != (255, 255, 255) for x in range(im.width)):
                fail(f"{name}: the header band's first row is not white")
            if name.startswith("top_"):
                step = name[4:-4]
                present = groups_in(os.path.join(d, f"agents_{step}.vtp"))
                pixels = [px[x, y] for y in range(im.height) for x in range(im.width)]
                for g in present:
                    label, test = COLOUR[g]
                    if not any(test(*p) for p in pixels):
                        fail(f"{name}: the frame holds {label} agents, but no pixel has that colour")
    print(f"png_readback: {len(pngs)} PNG files of {d} decoded by Pillow {Image.__version__}: all checks hold")
    return 0


if __name__ == "__main__":
    sys.exit(main())
