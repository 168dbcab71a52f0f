"""Patient anatomy: vessel meshes, smooth signed distance, landmarks, arch generator."""
