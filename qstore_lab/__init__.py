"""The main job (demo), the paper's experiments and the benchmarks: they drive the product
from outside, as a user would, over HTTP where the product is a service."""
