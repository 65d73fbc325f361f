# ROBI object Chrome_screw (BOP obj_id 2); schema dkpmv.objects.config.ObjectConfig.
# Select with `object=chrome_screw`; models_root: folder with the real ROBI Chrome_screw.stl (mm),
# null = the procedural CAD model (dkpmv/objects/cad.py).
name: chrome_screw
robi_name: Chrome_screw
obj_id: 2
symmetric: true
models_root: null
