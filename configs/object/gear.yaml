# ROBI object Gear (BOP obj_id 4); schema dkpmv.objects.config.ObjectConfig.
# Select with `object=gear`. Identity only: the meshes are paths.models_root
# (<models_root>/Gear.stl, mm; null = the procedural CAD model, dkpmv/objects/cad.py).
name: gear
robi_name: Gear
obj_id: 4
symmetric: true
