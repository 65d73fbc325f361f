# ROBI object DSub_connector (BOP obj_id 7); schema dkpmv.objects.config.ObjectConfig.
# Select with `object=dsub_connector`. Identity only: the meshes are paths.models_root
# (<models_root>/DSub_connector.stl, mm; null = the procedural CAD model, dkpmv/objects/cad.py).
name: dsub_connector
robi_name: DSub_connector
obj_id: 7
symmetric: true
