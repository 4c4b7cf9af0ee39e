// The one place the page sends commands: checks that this page may command (role, lease,
// connection), sends over the WebSocket, and reports refusals as notices. The emergency stop
// goes over the socket and REST at once, so it never waits for a stalled socket or a reconnect.

const ALWAYS_ALLOWED = new Set(['estop', 'lease_acquire', 'lease_release']);

export class Commands {
  constructor({ connection, store, notices, token }) {
    this.connection = connection;
    this.store = store;
    this.notices = notices;
    this.token = token;
  }

  /**
   * Send `action`; resolves with the result, or with null when it was refused (the reason is
   * shown). Never rejects, so callers need no catch.
   */
  async send(action, body, { quiet = false, timeoutMs } = {}) {
    const blocker = this.store.commandBlocker;
    if (blocker && !(ALWAYS_ALLOWED.has(action) && this.store.isOperator && this.store.connected)) {
      if (!quiet) this.notices.error(blocker);
      return null;
    }
    const patientUntil = timeoutMs ? Date.now() + timeoutMs : 0;
    for (;;) {
      try {
        return await this.connection.command(action, body, { timeoutMs });
      } catch (e) {
        // `busy`: the server is computing what this needs (the force-authority map, once per
        // start); a caller that said how long it waits asks again when the server says.
        const againMs = 1000 * (e.retryAfterS ?? 2);
        if (e.code === 'busy' && Date.now() + againMs < patientUntil) {
          await new Promise((resolve) => setTimeout(resolve, againMs));
          continue;
        }
        return this.refused(action, e);
      }
    }
  }

  /** Show why `action` was refused; null, as send's refusal. */
  refused(action, e) {
    const field = e.field ? ` (${e.field})` : '';
    this.notices.error(`${action.replace(/_/g, ' ')} refused: ${e.message}${field}`);
    return null;
  }

  /**
   * Emergency stop: currents to zero now. Sent over the socket and over REST at once, so it
   * neither waits for a reply on a stalled socket nor for a reconnect; the first confirmation
   * counts (the server latches one fault either way). Works whenever the page holds a token.
   */
  async estop(reason = 'emergency stop from the dashboard') {
    if (!this.token) {
      this.notices.error('Only an operator can stop the rig from this page (this page is view only).');
      return false;
    }
    const viaSocket = this.connection.open
      ? this.connection.command('estop', { reason }).then(() => 'the socket')
      : Promise.reject(new Error('socket: not connected'));
    const viaRest = fetch('/api/v1/estop', {
      method: 'POST',
      headers: { authorization: `Bearer ${this.token}`, 'content-type': 'application/json' },
      body: JSON.stringify({ reason }),
    }).then(async (res) => {
      if (res.ok) return 'REST';
      const body = await res.json().catch(() => ({}));
      throw new Error(`REST: HTTP ${res.status}${body.message ? ` (${body.message})` : ''}`);
    });
    try {
      const via = await Promise.any([viaSocket, viaRest]);
      this.notices.error(`EMERGENCY STOP (confirmed over ${via}): coils off. Reset to continue.`);
      return true;
    } catch (all) {
      const why = (all.errors || [all]).map((e) => e.message).join('; ');
      this.notices.error(`Emergency stop NOT confirmed: ${why}`);
      return false;
    }
  }
}
