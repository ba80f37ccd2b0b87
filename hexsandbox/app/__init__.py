"""The web app of ``hexsandbox serve``: the world loop thread, the viser scene and panel, the
FastAPI API and the training runs it starts. It reads snapshots of the world and sends edits as
commands; the world never imports it."""
