# ROBI object DIN_connector (BOP obj_id 6); schema dkpmv.objects.config.ObjectConfig.
# Select with `object=din_connector`. Identity only: the meshes are paths.models_root
# (<models_root>/DIN_connector.stl, mm; null = the procedural CAD model, dkpmv/objects/cad.py).
name: din_connector
robi_name: DIN_connector
obj_id: 6
symmetric: false
