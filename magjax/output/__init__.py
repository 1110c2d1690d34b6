"""What leaves magjax as files: video rendering, BVH, glTF / VRM export and retargeting onto avatars, and the checks of
files from elsewhere."""
