// The dashboard's recording card: an operator starts a run (name, every Nth frame) and stops
// it; everyone sees what is recording, for how long and how big. Recorded runs open in the
// replay page (/replay.html). State comes from GET /api/v1/runs?status=recording, refreshed on
// the run_started / run_stopped events and every few seconds while a run records.

const POLL_MS = 2000;

export class RecordingCard {
  constructor({ root, commands, connection, notices }) {
    this.root = root;
    this.commands = commands;
    this.notices = notices;
    this.name = root.querySelector('#run-name');
    this.decimation = root.querySelector('#run-frames');
    this.startButton = root.querySelector('#run-start');
    this.stopButton = root.querySelector('#run-stop');
    this.status = root.querySelector('#run-status');
    this.active = null;
    this.available = true;
    this.startButton.addEventListener('click', () => this.start());
    this.stopButton.addEventListener('click', () => this.stop());
    connection.on('event', (e) => {
      if (e.event === 'run_started' || e.event === 'run_stopped') this.refresh();
      if (e.event === 'run_stopped' && e.reason !== 'requested') {
        this.notices.error(`Recording of run ${e.run_id} stopped: ${e.reason.replace(/_/g, ' ')}`);
      }
    });
    connection.on('state', ({ state }) => {
      if (state === 'open') this.refresh();
    });
    setInterval(() => {
      if (this.active) this.refresh();
    }, POLL_MS);
    this.refresh();
  }

  async refresh() {
    try {
      const res = await fetch('/api/v1/runs?status=recording');
      if (res.status === 503) {
        this.available = false;
        this.active = null;
        this.status.textContent = 'This server records nothing (started without a data directory).';
        this.render();
        return;
      }
      if (!res.ok) return;
      this.available = true;
      this.active = (await res.json()).runs[0] || null;
      this.render();
    } catch {
      // Offline: the connection's status says so; keep the last state.
    }
  }

  render() {
    const a = this.active;
    this.root.dataset.recording = a ? 'yes' : 'no';
    this.startButton.hidden = !!a;
    this.stopButton.hidden = !a;
    this.startButton.toggleAttribute('data-unavailable', !this.available);
    if (!this.available) return;
    if (a) {
      const secs = Math.max(0, Date.now() / 1000 - a.started_unix_s);
      const size = a.size_bytes ? ` · ${(a.size_bytes / 1e6).toFixed(1)} MB` : '';
      const time = ` · ${secs.toFixed(0)} s`;
      this.status.textContent = `● Recording run ${a.id} “${a.name}”: ${a.ticks} ticks, ${a.frames} frames${time}${size}`;
    } else {
      this.status.textContent = 'Not recording.';
    }
  }

  async start() {
    const frames = Number(this.decimation.value);
    const body = { name: this.name.value.trim() || 'run', frame_decimation: frames };
    const run = await this.commands.send('start_run', body);
    if (run) {
      this.notices.info(`Recording run ${run.id} “${run.name}”.`);
      this.active = run;
      this.render();
    }
  }

  async stop() {
    const run = await this.commands.send('stop_run', this.active ? { id: this.active.id } : {});
    if (run) {
      this.notices.info(`Run ${run.id} stopped: ${run.ticks} ticks, ${run.frames} frames.`);
      this.active = null;
      this.render();
    }
  }
}
