"""Regenerate mtiso/analysis/calibration.json, the sphere calibration shipped with the
package (every scheme x aux; about 20 s on the 2-core machine).

    python scripts/make_calibration.py [PATH]

Run it after a change to the kernels, the schemes or ``mtiso.analysis.calibration``'s
radii and offsets; tests/test_calibration.py recomputes a sample of the shipped entries
and fails until the file is regenerated.
"""

import sys

from mtiso.analysis.calibration import SHIPPED, write_shipped

if __name__ == "__main__":
    write_shipped(sys.argv[1] if len(sys.argv) > 1 else SHIPPED)
