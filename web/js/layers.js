// The overlay layers an operator can hide (obstacles, path, planned path, trail, beads, target,
// force), kept in the browser between visits. Hiding a layer only changes this page's drawing.

import { LAYERS } from './overlay.js';

const KEY = 'microsteer.layers';

export class LayerToggles {
  constructor({ root, store, view }) {
    this.store = store;
    this.view = view;
    let saved = {};
    try {
      saved = JSON.parse(localStorage.getItem(KEY) || '{}');
    } catch {
      saved = {};
    }
    for (const box of root.querySelectorAll('[data-layer]')) {
      const name = box.dataset.layer;
      if (!LAYERS.includes(name)) continue;
      box.checked = saved[name] !== false;
      this.set(name, box.checked);
      box.addEventListener('change', () => {
        this.set(name, box.checked);
        this.save();
        this.view.invalidate();
      });
    }
  }

  set(name, shown) {
    if (shown) delete this.store.ui.layers[name];
    else this.store.ui.layers[name] = false;
  }

  save() {
    try {
      localStorage.setItem(KEY, JSON.stringify(this.store.ui.layers));
    } catch {
      // Private windows may refuse storage: the choice then lasts for this visit.
    }
  }
}
