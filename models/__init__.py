"""The corner network (paper section 3.2) and its variants."""
