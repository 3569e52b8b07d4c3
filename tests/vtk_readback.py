#!/usr/bin/python3
"""The runner's VTK files read back by the VTK library itself (python3-vtk9,
Debian's VTK 9.1), not by the runner's own reader: every file of DIR/run.pvd
must parse without a VTK error, and what it holds must agree with the run's
other outputs, which other code writes:

- agents_N.vtp: one point per agent of the LAMMPS dump's frame N, the same
  ids, and the positions and radii of the dump (both are printed with 9
  significant digits, so they agree to 1e-8 relative of the box: the last
  digit's rounding, 0.5e-9 relative, twice, plus the conversion);
  the biomass of each group summed over the points is stats.csv's biomass_G
  at step N (sums of at most a few 1e5 positive numbers of 9 digits: 1e-8
  relative);
- fields_N.vti: nx x ny x nz cells of side lx / nx, every field finite and
  >= 0, and density_G summed over the cells times the voxel volume is the
  same biomass_G (each agent's mass is spread over the voxels with weights
  that sum to 1: 1e-8 relative as above); density_EPS holds the EPS shells
  of the HET cells too, stats.csv's eps_shell_mass.

Usage: tests/vtk_readback.py DIR   (exit 0 when every check holds)
"""
import csv
import os
import sys
import xml.etree.ElementTree as ET

import vtk

from runner_outputs import resolved

GROUPS = ["HET", "AOB", "NOB", "EPS", "inert"]  # the runner's group numbers 0..4


class ErrorCatcher:
    """Collects VTK's error and warning events (a reader that cannot parse a
    file reports through them and may still return an empty data set)."""

    def __init__(self):
        self.messages = []

    def __call__(self, obj, event):
        self.messages.append(event)


def read(reader_class, path):
    reader = reader_class()
    catcher = ErrorCatcher()
    reader.AddObserver("ErrorEvent", catcher)
    reader.AddObserver("WarningEvent", catcher)
    reader.GetExecutive().AddObserver("ErrorEvent", catcher)
    reader.SetFileName(path)
    reader.Update()
    if catcher.messages:
        fail(f"{path}: VTK reported {catcher.messages}")
    return reader.GetOutput()


def values(arr):
    """A vtkDataArray's values as a list (without numpy, which the test does not need)."""
    return [arr.GetValue(i) for i in range(arr.GetNumberOfValues())]


def fail(msg):
    print(f"vtk_readback: FAIL: {msg}")
    sys.exit(1)


def dump_frames(path):
    """The LAMMPS text dump: {timestep: {id: (type, x, y, z, radius)}}."""
    frames = {}
    with open(path) as f:
        lines = f.read().split("\n")
    i = 0
    while i < len(lines):
        if lines[i] == "ITEM: TIMESTEP":
            step = int(lines[i + 1])
            n = int(lines[i + 3])
            assert lines[i + 8].startswith("ITEM: ATOMS id type x y z radius")
            atoms = {}
            for line in lines[i + 9:i + 9 + n]:
                a = line.split()
                atoms[int(a[0])] = (int(a[1]), float(a[2]), float(a[3]), float(a[4]), float(a[5]))
            frames[step] = atoms
            i += 9 + n
        else:
            i += 1
    return frames


def close(a, b, rel, scale=None):
    s = scale if scale is not None else max(abs(a), abs(b))
    return abs(a - b) <= rel * s


def main():
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    d = sys.argv[1]
    scene = resolved(os.path.join(d, "scene.resolved.ini"))
    lx, ly, lz = (float(scene[f"domain.{k}"]) for k in ("lx", "ly", "lz"))
    nx, ny, nz = (int(scene[f"grid.{k}"]) for k in ("nx", "ny", "nz"))
    h = lx / nx
    with open(os.path.join(d, "stats.csv")) as f:
        stats = {int(r["step"]): r for r in csv.DictReader(f)}
    frames = dump_frames(os.path.join(d, "agents.lammpstrj"))
    pvd = ET.parse(os.path.join(d, "run.pvd")).getroot()
    vtp_files = vti_files = 0
    for ds in pvd.iter("DataSet"):
        name = ds.get("file")
        path = os.path.join(d, name)
        step = int(name.split("_")[1].split(".")[0])
        row = stats[step]
        if ds.get("part") == "0":
            poly = read(vtk.vtkXMLPolyDataReader, path)
            n = poly.GetNumberOfPoints()
            frame = frames[step]
            if n != len(frame) or n != int(row["agents"]):
                fail(f"{name}: {n} points, the dump's frame {len(frame)}, stats.csv {row['agents']}")
            if poly.GetNumberOfVerts() != n:
                fail(f"{name}: {poly.GetNumberOfVerts()} vertices for {n} points")
            pd = poly.GetPointData()
            arrays = {}
            for a in ("radius", "group", "id", "biomass", "eps_mass"):
                arr = pd.GetArray(a)
                if arr is None or arr.GetNumberOfTuples() != n:
                    fail(f"{name}: point data {a} missing or of the wrong length")
                arrays[a] = values(arr)
            pts = [poly.GetPoint(k) for k in range(n)]
            box = max(lx, ly, lz)
            for k in range(n):
                t, x, y, z, r = frame[int(arrays["id"][k])]
                if t != int(arrays["group"][k]) + 1:
                    fail(f"{name}: agent {arrays['id'][k]} has group {arrays['group'][k]}, the dump's type {t}")
                for got, want in ((pts[k][0], x), (pts[k][1], y), (pts[k][2], z), (arrays["radius"][k], r)):
                    if not close(got, want, 1e-8, box):
                        fail(f"{name}: agent {arrays['id'][k]}: {got} against the dump's {want}")
            for g, gname in enumerate(GROUPS):
                total = sum(m for m, gg in zip(arrays["biomass"], arrays["group"]) if gg == g)
                want = float(row[f"biomass_{gname}"])
                if not close(total, want, 1e-8):
                    fail(f"{name}: biomass of {gname} {total} against stats.csv's {want}")
            vtp_files += 1
        else:
            img = read(vtk.vtkXMLImageDataReader, path)
            if img.GetNumberOfCells() != nx * ny * nz:
                fail(f"{name}: {img.GetNumberOfCells()} cells, the grid has {nx * ny * nz}")
            sp = img.GetSpacing()
            if not all(close(s, h, 1e-8) for s in sp):
                fail(f"{name}: spacing {sp}, the voxel side is {h}")
            cd = img.GetCellData()
            names = [cd.GetArrayName(i) for i in range(cd.GetNumberOfArrays())]
            for a in names:
                v = values(cd.GetArray(a))
                if not (len(v) == nx * ny * nz and all(0 <= x < float("inf") for x in v)):
                    fail(f"{name}: field {a} is not finite and >= 0 in every cell")
            for gname in GROUPS:
                a = f"density_{gname}"
                if a not in names:
                    continue
                total = sum(values(cd.GetArray(a))) * h * h * h
                want = float(row[f"biomass_{gname}"])
                what = f"biomass_{gname}"
                if gname == "EPS":
                    want += float(row["eps_shell_mass"])  # density_EPS holds the HET cells' shells too
                    what += " + eps_shell_mass"
                if not close(total, want, 1e-8):
                    fail(f"{name}: {a} integrates to {total} kg against stats.csv's {what}, {want} kg")
            vti_files += 1
    if vtp_files == 0 or vti_files == 0:
        fail(f"run.pvd lists {vtp_files} .vtp and {vti_files} .vti files")
    print(f"vtk_readback: {vtp_files} .vtp and {vti_files} .vti files of {d} read by VTK {vtk.vtkVersion.GetVTKVersion()}: all checks hold")
    return 0


if __name__ == "__main__":
    sys.exit(main())
