# ROBI object DIN_connector (BOP obj_id 6); schema dkpmv.objects.config.ObjectConfig.
# Select with `object=din_connector`; models_root: folder with the real ROBI DIN_connector.stl (mm),
# null = the procedural CAD model (dkpmv/objects/cad.py).
name: din_connector
robi_name: DIN_connector
obj_id: 6
symmetric: false
models_root: null
