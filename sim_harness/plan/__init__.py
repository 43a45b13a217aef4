"""What a run is before it runs: the paper's scenarios and the defenders they are compared
with."""
