# Where the rotation errors of a finished evaluation are (scripts/error_axes.py): the rotation
# error of every ADD-matched valid ground truth split over the object's principal axes.
#   python scripts/error_axes.py run_dir=outputs/eval/<run>               # solvers=[dkpmv]
#   python scripts/error_axes.py run_dir=outputs/eval/<run> 'solvers=[dkpmv,min3p]' 'objects=[gear]'
# Schema dkpmv.eval.error_axes.ErrorAxesConfig (run_dir is required).
defaults:
  - error_axes_schema
  - _self_

hydra:
  run:
    dir: ${run_dir}
  output_subdir: null
  job:
    chdir: false
