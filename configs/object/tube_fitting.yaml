# ROBI object Tube_fitting (BOP obj_id 1); schema dkpmv.objects.config.ObjectConfig.
# Select with `object=tube_fitting`. Identity only: the meshes are paths.models_root
# (<models_root>/Tube_fitting.stl, mm; null = the procedural CAD model, dkpmv/objects/cad.py).
name: tube_fitting
robi_name: Tube_fitting
obj_id: 1
symmetric: true
