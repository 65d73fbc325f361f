# ROBI object Zigzag (BOP obj_id 5); schema dkpmv.objects.config.ObjectConfig.
# Select with `object=zigzag`; models_root: folder with the real ROBI Zigzag.stl (mm),
# null = the procedural CAD model (dkpmv/objects/cad.py).
name: zigzag
robi_name: Zigzag
obj_id: 5
symmetric: false
models_root: null
