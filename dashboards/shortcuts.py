"""Keyboard shortcuts of the episode view (space plays/pauses, ← / → move the step slider by one),
and a browser-history entry per step (so Back/Forward walk the steps).

Streamlit has no key bindings, so a small script in the page (``st.html``, JavaScript allowed;
the text is this module's constant, never user input) clicks the *play* toggle, or focuses the
step slider and hands it the key (after which the focused slider takes the arrows itself). Keys
typed into a text field are left alone.
"""

from __future__ import annotations

import streamlit as st

SCRIPT = """<script>
(() => {
  const doc = document;
  if (doc.__ghostShortcuts) return;
  doc.__ghostShortcuts = true;
  // The slider's URL binding replaces the history entry; a step change gets its own entry instead,
  // so Back/Forward walk the steps (any other URL change is left as Streamlit makes it).
  const replace = history.replaceState.bind(history);
  const rest = (u) => { const p = new URLSearchParams(u.search); p.delete('step'); return u.pathname + '?' + p; };
  history.replaceState = (state, title, url) => {
    const to = new URL(url || location.href, location.href), from = new URL(location.href);
    if (to.searchParams.get('step') !== from.searchParams.get('step') && rest(to) === rest(from)) {
      return history.pushState(state, title, url);
    }
    return replace(state, title, url);
  };
  const stepSlider = () => [...doc.querySelectorAll('[data-testid="stSlider"]')]
    .find(d => (d.innerText || '').trim().startsWith('step'));
  doc.addEventListener('keydown', (e) => {
    const t = e.target;
    if (e.altKey || e.ctrlKey || e.metaKey) return;
    const typing = t && ((t.tagName === 'INPUT' && !['checkbox', 'radio'].includes(t.type))
                         || t.tagName === 'TEXTAREA' || t.isContentEditable);
    if (typing) return;
    if (e.key === ' ') {
      const play = [...doc.querySelectorAll('label')].find(l => (l.innerText || '').trim() === 'play');
      if (play) { e.preventDefault(); play.click(); }
    } else if (e.key === 'ArrowRight' || e.key === 'ArrowLeft') {
      const box = stepSlider();
      const thumb = box && box.querySelector('input[type="range"]');
      if (thumb && doc.activeElement !== thumb) {  // focused, the slider handles arrows itself
        e.preventDefault();
        thumb.focus();
        // the slider's own key handler (React reads the event, trusted or not) moves and commits it
        thumb.dispatchEvent(new KeyboardEvent('keydown', {key: e.key, code: e.key, bubbles: true, cancelable: true}));
      }
    }
  });
})();
</script>"""


def install() -> None:
    st.html(SCRIPT, unsafe_allow_javascript=True)
