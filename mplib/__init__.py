"""mplib: learn driving motion primitives from logs (Wang et al., ITSC 2018)."""
