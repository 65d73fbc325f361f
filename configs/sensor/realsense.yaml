# Intel RealSense D415 colour camera as in ROBI (RGB 1280x720). DESIGN.md §5.
# Its values are dkpmv.data.sensors.SENSORS["realsense"] (the one place they are written),
# stored as sensor/realsense_spec; override a field here or on the command line: sensor.cx=640
defaults:
  - realsense_spec
  - _self_
