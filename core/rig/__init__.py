"""Bodies on rigs: bone mapping, retargeting, the whole-body model and the legs."""
