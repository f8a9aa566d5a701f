"""Seeing a retargeted clip: an offscreen mp4 (video.py, MuJoCo + ffmpeg) and an interactive
browser viewer (viewer.py, viser). Nothing is imported here, so the heavy optional packages
load only when a module is used."""
