# ROBI object Zigzag (BOP obj_id 5); schema dkpmv.objects.config.ObjectConfig.
# Select with `object=zigzag`. Identity only: the meshes are paths.models_root
# (<models_root>/Zigzag.stl, mm; null = the procedural CAD model, dkpmv/objects/cad.py).
name: zigzag
robi_name: Zigzag
obj_id: 5
symmetric: false
