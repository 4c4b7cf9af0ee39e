// Keyboard shortcuts. Shift+Space is the emergency stop and works everywhere, even while a
// text field has focus (the space is swallowed). Every other shortcut is ignored while the
// operator types in a field. `?` shows the list.

export const SHORTCUTS = [
  ['Shift+Space', 'Emergency stop (works everywhere, also while typing)'],
  ['?', 'Show or hide this list'],
  ['Esc', 'Cancel: a drag, then the selection, then the click mode'],
  ['t', 'Click mode: place target'],
  ['w', 'Click mode: waypoints'],
  ['o', 'Click mode: obstacles'],
  ['p', 'Click mode: select particle'],
  ['v', 'Click mode: look (clicks do nothing)'],
  ['Delete / Backspace', 'Remove the selected waypoint or obstacle'],
  ['g', 'Go'],
  ['h', 'Hold (stop moving, hold the bead where it is)'],
  ['s', 'Stop (coils off, run ended)'],
  ['a', 'Plan A*'],
  ['f', 'Plan with the potential field'],
  ['c', 'Plan combined (A* + potential field)'],
  ['m', 'Show or hide the A* cost map'],
  ['+ / -', 'Zoom the image in or out (also the wheel; drag in Look mode or with the middle button to pan)'],
  ['0', 'Show the whole image'],
];

/** True when keys typed now go into a field. */
export function isTyping(target) {
  if (!(target instanceof HTMLElement)) return false;
  if (target.isContentEditable) return true;
  if (target.tagName === 'TEXTAREA' || target.tagName === 'SELECT') return true;
  if (target.tagName !== 'INPUT') return false;
  return !['checkbox', 'radio', 'button', 'submit', 'reset', 'range', 'color'].includes(target.type);
}

export function installShortcuts({ actions, help }) {
  const body = help.querySelector('tbody');
  for (const [key, what] of SHORTCUTS) {
    const tr = document.createElement('tr');
    const k = document.createElement('td');
    for (const part of key.split(' / ')) {
      const kbd = document.createElement('kbd');
      kbd.textContent = part;
      k.append(kbd, ' ');
    }
    const w = document.createElement('td');
    w.textContent = what;
    tr.append(k, w);
    body.append(tr);
  }
  const toggleHelp = () => (help.open ? help.close() : help.showModal());
  help.querySelector('button.close').addEventListener('click', () => help.close());

  const isEstop = (e) => e.shiftKey && (e.code === 'Space' || e.key === ' ');
  window.addEventListener(
    'keydown',
    (e) => {
      if (isEstop(e)) {
        e.preventDefault();
        e.stopPropagation();
        if (!e.repeat) actions.estop();
        return;
      }
      if (isTyping(e.target)) return;
      // A held key repeats: a command is sent once per press.
      if (e.repeat) return;
      if (e.ctrlKey || e.metaKey || e.altKey) return;
      if (help.open && e.key !== '?' && e.key !== 'Escape') return;
      const run = {
        '?': toggleHelp,
        Escape: actions.escape,
        t: () => actions.mode('target'),
        w: () => actions.mode('waypoints'),
        o: () => actions.mode('obstacles'),
        p: () => actions.mode('select'),
        v: () => actions.mode('look'),
        Delete: actions.deleteSelection,
        Backspace: actions.deleteSelection,
        g: actions.go,
        h: actions.hold,
        s: actions.stop,
        a: () => actions.plan('astar'),
        f: () => actions.plan('potential'),
        c: () => actions.plan('combined'),
        m: actions.toggleCostMap,
        '+': actions.zoomIn,
        '=': actions.zoomIn,
        '-': actions.zoomOut,
        0: actions.fit,
      }[e.key];
      if (!run) return;
      // Esc in the open dialog closes it (the browser does that); nothing else.
      if (e.key === 'Escape' && help.open) return;
      e.preventDefault();
      run();
    },
    true,
  );
  // A focused button would "click" on the space's release: swallow that too.
  window.addEventListener(
    'keyup',
    (e) => {
      if (isEstop(e)) e.preventDefault();
    },
    true,
  );
  document.getElementById('btn-help').addEventListener('click', toggleHelp);
}
