# Ensenso N35 left camera as in ROBI (grayscale 1280x1024). DESIGN.md §5.
name: ensenso
folder: Ensenso
image_dir: Stereo
image_prefix: LEFT_
image_ext: .bmp
grayscale: true
width: 1280
height: 1024
fx: 1083.097046
fy: 1083.097046
cx: 379.326874
cy: 509.437195
