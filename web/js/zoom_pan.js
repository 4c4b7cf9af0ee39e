// Zoom and pan gestures on the camera canvas (the view does the arithmetic, camera_view.js):
//   wheel                 zoom about the pointer, in every click mode
//   middle-button drag    pan, in every click mode
//   drag in Look mode     pan (Look's clicks do nothing else); two fingers pinch to zoom
//   double-click in Look  back to the whole image
//   + / - / Fit buttons   the same from the keyboard or a touch screen
// The other click modes keep the left button for their own gestures.

/** One wheel notch (deltaY 100) zooms by this factor. */
const WHEEL_ZOOM_PER_100 = 1.25;
/** A button press zooms by this factor. */
const BUTTON_ZOOM = 1.5;

export function installZoomPan({ canvas, view, store, buttons }) {
  const pointers = new Map(); // pointerId -> {x, y}, the pointers panning or pinching
  let pinchGap = null;
  const inLook = () => store.ui.mode === 'look';

  canvas.addEventListener(
    'wheel',
    (e) => {
      e.preventDefault();
      const lines = e.deltaMode === 1 ? 33 : e.deltaMode === 2 ? 300 : 1;
      view.zoomBy(WHEEL_ZOOM_PER_100 ** ((-e.deltaY * lines) / 100), e.clientX, e.clientY);
    },
    { passive: false },
  );

  canvas.addEventListener('pointerdown', (e) => {
    const pan = e.button === 1 || (e.button === 0 && inLook());
    if (!pan) return;
    e.preventDefault(); // no middle-button autoscroll
    canvas.setPointerCapture(e.pointerId);
    pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
    pinchGap = pointers.size === 2 ? gap() : null;
    canvas.dataset.panning = 'true';
  });

  canvas.addEventListener('pointermove', (e) => {
    const last = pointers.get(e.pointerId);
    if (!last) return;
    if (pointers.size === 1) {
      view.panBy(e.clientX - last.x, e.clientY - last.y);
      pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
      return;
    }
    pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
    const now = gap();
    if (pinchGap && now.d > 0) view.zoomBy(now.d / pinchGap.d, now.x, now.y);
    pinchGap = now;
  });

  const end = (e) => {
    if (!pointers.delete(e.pointerId)) return;
    pinchGap = pointers.size === 2 ? gap() : null;
    if (pointers.size === 0) delete canvas.dataset.panning;
  };
  canvas.addEventListener('pointerup', end);
  canvas.addEventListener('pointercancel', end);

  canvas.addEventListener('dblclick', (e) => {
    if (inLook()) {
      e.preventDefault();
      view.resetView();
    }
  });

  buttons.zoomIn.addEventListener('click', () => view.zoomBy(BUTTON_ZOOM));
  buttons.zoomOut.addEventListener('click', () => view.zoomBy(1 / BUTTON_ZOOM));
  buttons.fit.addEventListener('click', () => view.resetView());

  /** The two pinching pointers' distance and midpoint [client px]. */
  function gap() {
    const [a, b] = [...pointers.values()];
    return { d: Math.hypot(a.x - b.x, a.y - b.y), x: (a.x + b.x) / 2, y: (a.y + b.y) / 2 };
  }

  return {
    zoomIn: () => view.zoomBy(BUTTON_ZOOM),
    zoomOut: () => view.zoomBy(1 / BUTTON_ZOOM),
    fit: () => view.resetView(),
  };
}
