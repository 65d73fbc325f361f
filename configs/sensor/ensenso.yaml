# Ensenso N35 left camera as in ROBI (grayscale 1280x1024). DESIGN.md §5.
# Its values are dkpmv.data.sensors.SENSORS["ensenso"] (the one place they are written),
# stored as sensor/ensenso_spec; override a field here or on the command line: sensor.cx=380
defaults:
  - ensenso_spec
  - _self_
