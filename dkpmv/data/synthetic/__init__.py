"""Synthetic bin-picking scenes written in the ROBI layouts (DESIGN.md §5, §6).

    physics.py   pybullet pile in a bin (convex decomposition of concave parts, cached)
    cameras.py   views on a cap above the bin (OpenCV axes)
    render.py    pyrender/EGL: image, depth, instance masks, visibility, boxes
    writers.py   the synthetic training layout and the multi-view test layout
    engine.py    generate_scene(mesh, EngineConfig, seed) and render_dataset(DatasetConfig)
    config.py    SceneConfig, CameraConfig, RenderConfig, EngineConfig

Submodules are imported explicitly (``render`` creates EGL contexts; nothing here does).
"""
