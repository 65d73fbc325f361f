# Intel RealSense D415 colour camera as in ROBI (RGB 1280x720). DESIGN.md §5.
name: realsense
folder: RealSense
image_dir: Color
image_prefix: RGB_
image_ext: .bmp
grayscale: false
width: 1280
height: 720
fx: 923.844666
fy: 923.844666
cx: 644.324097
cy: 361.015259
