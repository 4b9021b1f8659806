"""``audible-shapes shapes ...``: list, show, render and label shapes.

Subcommands
-----------
``list [--categories] [--json]``
    The default set (name, category, super-category, size class, size range,
    materials), or with ``--categories`` every procedural category and its parameters.
``show NAME [-o PNG] [--size-m S]``
    Labels and computed attributes of one shape (a default-set name, ``category:seed``
    or a mesh file); ``-o`` renders it to a PNG.
``attributes MESH [--json] [--size-m S] [--no-repair]``
    The nine 3D shape attributes of any mesh (or shape name); ``--json`` prints one
    boolean per attribute.
``check MESH [--repair] [-o FIXED]``
    Validate a user's mesh; with ``--repair``, repair it and optionally write the result.
``figure -o PNG [--columns N]``
    A grid of renders of the default set (the README figure).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

__all__ = ["register", "render_shape_grid", "render_mesh"]

#: Base colour of each material in renders (RGB in [0, 1]); the shape is drawn in its most common material.
MATERIAL_COLORS = {
    "ceramic": (0.93, 0.91, 0.86),
    "polystyrene": (0.95, 0.55, 0.35),
    "steel": (0.62, 0.65, 0.70),
    "mdf": (0.72, 0.58, 0.42),
    "wood": (0.70, 0.50, 0.30),
    "polycarbonate": (0.45, 0.65, 0.90),
    "aluminum": (0.80, 0.82, 0.85),
    "glass": (0.60, 0.85, 0.85),
    "granite": (0.55, 0.52, 0.50),
    "slate": (0.38, 0.40, 0.44),
    "oak": (0.62, 0.44, 0.26),
    "marble": (0.92, 0.92, 0.90),
}


def _mesh_axes(ax, mesh, *, color=(0.7, 0.7, 0.7), title: str | None = None) -> None:
    """Draw a unit-scale mesh on a 3-D axis with Lambert shading (a light from the upper left)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    import trimesh

    # split long triangles so that matplotlib's per-polygon depth sort looks right
    scale = float(np.linalg.norm(mesh.extents)) or 1.0
    vertices, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=0.06 * scale, max_iter=6)
    normals = trimesh.Trimesh(vertices, faces, process=False).face_normals
    light = np.array([-0.4, -0.6, 0.7])
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.clip(normals @ light, 0.0, 1.0)
    colors = np.clip(np.asarray(color)[None, :] * shade[:, None], 0.0, 1.0)
    collection = Poly3DCollection(vertices[faces], facecolors=colors, edgecolors=colors, linewidths=0.3)
    ax.add_collection3d(collection)
    center = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    half = 0.5 * float(np.max(vertices.max(axis=0) - vertices.min(axis=0)))
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), center):
        setter(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=22, azim=-60)
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=8, pad=0)


def render_mesh(mesh, path: str | Path, *, title: str = "", color=(0.7, 0.7, 0.7)) -> Path:
    """Render one mesh to a PNG (matplotlib, shaded polygons)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(4, 4), dpi=120)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    _mesh_axes(ax, mesh, color=color, title=title)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def render_shape_grid(shapes, path: str | Path, *, columns: int = 8, dpi: int = 110) -> Path:
    """A grid of renders, one per shape, titled ``name`` and ``category · size class``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if columns < 1:
        raise ValueError(f"columns must be >= 1; got {columns}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = math.ceil(len(shapes) / columns)
    fig = plt.figure(figsize=(2.0 * columns, 2.15 * rows), dpi=dpi)
    for index, shape in enumerate(shapes):
        ax = fig.add_subplot(rows, columns, index + 1, projection="3d")
        color = MATERIAL_COLORS.get(shape.primary_material, (0.7, 0.7, 0.7))
        _mesh_axes(ax, shape.mesh, color=color, title=f"{shape.name}\n{shape.super_category} · {shape.size_class}")
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.97, wspace=0.0, hspace=0.12)
    fig.savefig(path)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------------
# subcommands
# ------------------------------------------------------------------------------------------------


def _resolve(name: str, size_m: float | None):
    """A default-set name, ``category:seed``, or a mesh file (which needs ``size_m``)."""
    from synth.errors import ConfigError
    from synth.geometry.shapes import get_shape

    if Path(name).exists():
        if size_m is None:
            raise ConfigError(f"{name} is a mesh file: give its real size with --size-m (bounding-box diagonal, metres)")
        from synth.geometry.usermesh import load_user_shape

        return load_user_shape(name, size_m=size_m)
    return get_shape(name)


def _cmd_list(args: argparse.Namespace) -> int:
    from synth.geometry.shapes import category_parameters, default_shape_names, get_shape, load_library

    library = load_library()
    if args.categories:
        rows = []
        for name, labels in library.categories.items():
            parameters = {
                key: {"low": spec.low, "high": spec.high, "integer": spec.integer, "doc": spec.doc}
                for key, spec in category_parameters(name).items()
            }
            rows.append({"category": name, "super_category": labels.super_category,
                         "size_class": labels.size_class, "size_range_m": list(labels.size_range_m),
                         "materials": list(labels.materials), "description": labels.description,
                         "parameters": parameters})
        if args.json:
            print(json.dumps(rows, indent=2))
            return 0
        print(f"{len(rows)} categories in {len({r['super_category'] for r in rows})} super-categories")
        for row in rows:
            low, high = row["size_range_m"]
            print(f"{row['category']:14s} {row['super_category']:16s} {row['size_class']:7s} "
                  f"{low:.2f}-{high:.2f} m  {row['description']}")
            for key, spec in row["parameters"].items():
                kind = "int" if spec["integer"] else "float"
                print(f"    {key:18s} {kind:5s} [{spec['low']:g}, {spec['high']:g}]  {spec['doc']}")
        return 0
    rows = []
    for name in default_shape_names():
        shape = get_shape(name)
        rows.append({"name": name, "category": shape.category, "super_category": shape.super_category,
                     "size_class": shape.size_class, "size_range_m": list(shape.size_range_m),
                     "default_size_m": shape.default_size_m, "materials": list(shape.materials),
                     "n_faces": shape.n_faces})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"default set: {len(rows)} shapes")
    print(f"{'name':22s} {'category':13s} {'super-category':16s} {'size':7s} {'range (m)':11s} {'faces':>5s}  materials")
    for row in rows:
        low, high = row["size_range_m"]
        print(f"{row['name']:22s} {row['category']:13s} {row['super_category']:16s} {row['size_class']:7s} "
              f"{low:.2f}-{high:.2f}   {row['n_faces']:5d}  {', '.join(row['materials'])}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    shape = _resolve(args.name, args.size_m)
    attributes = shape.attributes
    print(f"name:            {shape.name}")
    print(f"category:        {shape.category} ({shape.super_category})")
    print(f"size class:      {shape.size_class}, {shape.size_range_m[0]:.3g}-{shape.size_range_m[1]:.3g} m "
          f"(default {shape.default_size_m:.3g} m)")
    print(f"materials:       {', '.join(shape.materials)}")
    print(f"surface:         {len(shape.vertices)} vertices, {shape.n_faces} faces, source {shape.source}")
    if shape.parameters:
        print("parameters:      " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                           for k, v in shape.parameters.items()))
    print("attributes:      " + ", ".join(name for name, value in attributes.as_dict().items() if value))
    if args.output:
        color = MATERIAL_COLORS.get(shape.primary_material, (0.7, 0.7, 0.7))
        out = render_mesh(shape.mesh, args.output, title=f"{shape.name} ({shape.category})", color=color)
        print(f"wrote {out}")
    return 0


def _cmd_attributes(args: argparse.Namespace) -> int:
    from synth.geometry.attributes import compute_attributes
    from synth.geometry.shapes import get_shape

    if Path(args.mesh).exists():
        from synth.geometry.usermesh import read_mesh, repair_mesh, validate_mesh

        mesh = read_mesh(args.mesh)
        report = validate_mesh(mesh)
        if not report.ok:
            if args.no_repair:
                report.raise_if_invalid(what=str(args.mesh))
            mesh, log = repair_mesh(mesh)
            for line in log:
                print(f"repaired: {line}", file=sys.stderr)
        attributes = compute_attributes(mesh)
    else:
        attributes = get_shape(args.mesh).attributes
    if args.json:
        print(json.dumps(attributes.as_dict(), indent=2))
        return 0
    for name, value in attributes.as_dict().items():
        print(f"{name:20s} {'yes' if value else 'no':3s}  {attributes.explain(name)}")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from synth.geometry.usermesh import read_mesh, repair_mesh, validate_mesh

    mesh = read_mesh(args.mesh)
    report = validate_mesh(mesh)
    print(report.describe())
    if not args.repair:
        return 0 if report.ok else 1
    repaired, log = repair_mesh(mesh)
    for line in log:
        print(f"repaired: {line}")
    print(validate_mesh(repaired).describe())
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        repaired.export(args.output)
        print(f"wrote {args.output}")
    return 0


def _cmd_figure(args: argparse.Namespace) -> int:
    from synth.geometry.shapes import default_shapes

    shapes = default_shapes()
    out = render_shape_grid(shapes, args.output, columns=args.columns)
    print(f"wrote {out} ({len(shapes)} shapes)")
    return 0


def register(subparsers) -> None:
    """Add the ``shapes`` command and its subcommands."""
    parser = subparsers.add_parser("shapes", help="the procedural shape library, attributes and user meshes",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="shapes_command", metavar="SUBCOMMAND")
    sub.required = True

    p = sub.add_parser("list", help="list the default set (or the categories)")
    p.add_argument("--categories", action="store_true", help="list procedural categories and their parameters")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_list)

    p = sub.add_parser("show", help="labels and attributes of one shape, optionally rendered")
    p.add_argument("name", help="default-set name, 'category:seed', or a mesh file")
    p.add_argument("-o", "--output", metavar="PNG", help="render to this PNG")
    p.add_argument("--size-m", type=float, default=None, help="real bounding-box diagonal of a mesh file, metres")
    p.set_defaults(func=_cmd_show)

    p = sub.add_parser("attributes", help="the nine 3D shape attributes of a mesh")
    p.add_argument("mesh", help="mesh file (OBJ, STL, PLY, OFF, GLB) or shape name")
    p.add_argument("--json", action="store_true", help="print one boolean per attribute as JSON")
    p.add_argument("--no-repair", action="store_true", help="refuse meshes that need repair instead of repairing")
    p.set_defaults(func=_cmd_attributes)

    p = sub.add_parser("check", help="validate (and repair) a user's mesh")
    p.add_argument("mesh", help="mesh file (OBJ, STL, PLY, OFF, GLB)")
    p.add_argument("--repair", action="store_true", help="repair what can be repaired")
    p.add_argument("-o", "--output", metavar="FILE", help="write the repaired mesh here (with --repair)")
    p.set_defaults(func=_cmd_check)

    p = sub.add_parser("figure", help="render the default set as a grid (the README figure)")
    p.add_argument("-o", "--output", required=True, metavar="PNG", help="output PNG")
    p.add_argument("--columns", type=int, default=8, help="shapes per row (default 8)")
    p.set_defaults(func=_cmd_figure)


if __name__ == "__main__":  # pragma: no cover
    from experiments.cli import main

    sys.exit(main(["shapes", *sys.argv[1:]]))
