"""filtered-nerf: depth of field and motion blur from a NeRF in one evaluation per pixel."""
