"""`morpheus eval expressions`: the paper's recognition test, on the twin through the real services."""
