"""Look at KeypointNet training labels: a PNG grid of crops with their keypoints drawn
(:mod:`dkpmv.data.show_dataset`; ``--help`` lists the options).

    python scripts/show_dataset.py --object gear --root data/synthetic --num 16 \\
        --out outputs/show_dataset/gear.png
"""

from dkpmv.data.show_dataset import main

if __name__ == "__main__":
    main()
