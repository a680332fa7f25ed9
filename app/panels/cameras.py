"""The camera panels' view: head and wrist images from the studio's camera feed (:mod:`app.live.camera_feed`)."""

from __future__ import annotations

import numpy as np

from app.panels.common import PanelContext


class CameraPanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        size = ctx.studio.config.panel_size
        blank = np.zeros((size, size, 3), dtype=np.uint8)
        self.images = {}
        self._cams: tuple[str, ...] = ()
        self._blank = blank
        self._version = 0
        self.shown = 0  # frames pushed to this browser
        self.rate = ctx.client.gui.add_markdown("")
        self._build(tuple(ctx.studio.env.robot.cameras))

    def _build(self, cams: tuple[str, ...]) -> None:
        for h in self.images.values():
            h.remove()
        gui = self.ctx.client.gui
        self.images = {c: gui.add_image(self._blank, label=c, format="jpeg", jpeg_quality=80) for c in cams}
        self._cams = cams

    def refresh(self, snap) -> None:
        feed = self.ctx.studio.cameras
        version, frame = feed.frames.get()
        if frame is None or version == self._version:
            return
        self._version = version
        cams = tuple(frame.images)
        if cams != self._cams:
            self._build(cams)
        for cam, img in frame.images.items():
            self.images[cam].image = img
        self.shown += 1
        if self.shown % 10 == 0:
            slowed = " · slowed while episodes save" if feed.slowed() else ""
            self.rate.content = (
                f"camera feed {feed.meter.rate():.1f} Hz (render {feed.meter.percentiles_ms()[0]:.0f} ms){slowed}"
            )
