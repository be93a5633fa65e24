"""What the jitted measures of a mesh (:mod:`mtiso.analysis.mesh`) and their numpy twin for
small meshes (:mod:`mtiso.analysis.smallmesh`) share, so that neither imports the other:
the angle histograms' bins and fdlibm's arcsine ratio."""

BIN_WIDTH = 0.01  # degrees: the angle histograms the percentiles are read from
N_BINS = 18000  # 0 to 180 degrees (plus one bin for 180 itself)


def asin_ratio(z):
    """fdlibm's rational approximation R(z) of (asin(sqrt(z)) - sqrt(z)) / sqrt(z)^3: for
    a number (jitted in mesh, ``_asin_ratio``) or elementwise for an array (smallmesh)."""
    p = z * (1.66666666666666657415e-01 + z * (-3.25565818622400915405e-01 + z * (
        2.01212532134862925881e-01 + z * (-4.00555345006794114027e-02 + z * (
            7.91534994289814532176e-04 + z * 3.47933107596021167570e-05)))))
    q = 1.0 + z * (-2.40339491173441421878e+00 + z * (2.02094576023350569471e+00 + z * (
        -6.88283971605453293030e-01 + z * 7.70381505559019352791e-02)))
    return p / q
