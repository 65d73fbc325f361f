# ROBI object Eye_bolt (BOP obj_id 3); schema dkpmv.objects.config.ObjectConfig.
# Select with `object=eye_bolt`. Identity only: the meshes are paths.models_root
# (<models_root>/Eye_bolt.stl, mm; null = the procedural CAD model, dkpmv/objects/cad.py).
name: eye_bolt
robi_name: Eye_bolt
obj_id: 3
symmetric: true
