image: intel.pgm
mode: trinary
resolution: 0.05
origin: [-11.506730, -24.202784, 0.000000]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
