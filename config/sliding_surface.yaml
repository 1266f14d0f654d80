# Sliding variable s = e2 + lambda * e1 (Eq. A.4), shared by every sliding mode controller (Sec. 5).
/**:
  ros__parameters:
    surface_slope: 10.0       # lambda, 1/s
