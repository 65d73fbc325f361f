# ROBI object Chrome_screw (BOP obj_id 2); schema dkpmv.objects.config.ObjectConfig.
# Select with `object=chrome_screw`. Identity only: the meshes are paths.models_root
# (<models_root>/Chrome_screw.stl, mm; null = the procedural CAD model, dkpmv/objects/cad.py).
name: chrome_screw
robi_name: Chrome_screw
obj_id: 2
symmetric: true
