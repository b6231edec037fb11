"""The pinned CAD stack imports together and both CAD front ends make shapes."""


def test_cad_stack_imports_together_and_makes_shapes():
    import build123d
    import cadquery
    import OCP  # noqa: F401  (the one shared OpenCascade binding)
    import pymeshlab  # noqa: F401
    import scipy  # noqa: F401
    import trimesh

    box = build123d.Box(10, 20, 30)
    assert abs(box.volume - 6000.0) < 1e-6
    cq_box = cadquery.Workplane().box(10, 20, 30).val()
    assert abs(cq_box.Volume() - 6000.0) < 1e-6
    # Shapes cross between the front ends through the shared OCP TopoDS type.
    assert abs(cadquery.Shape.cast(box.wrapped).Volume() - 6000.0) < 1e-6
    assert trimesh.creation.box((1, 2, 3)).volume == 6.0


def test_manifold3d_union():
    import manifold3d

    a = manifold3d.Manifold.cube((1, 1, 1))
    b = manifold3d.Manifold.cube((1, 1, 1)).translate((0.5, 0, 0))
    assert abs((a + b).volume() - 1.5) < 1e-9
