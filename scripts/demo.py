"""``make demo``: the method on the embedded synthetic Gear data, in one command: render
test scenes, evaluate the shipped weights, infer one scene, a short training run, the AR
tables (:mod:`dkpmv.demo`; ``--help`` lists the options).
"""

from dkpmv.demo import main

if __name__ == "__main__":
    main()
