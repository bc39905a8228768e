"""What a reader sees of an HTML page: its text, tags dropped, spaces collapsed.

Report tests assert content on this rather than on the page's markup and line
breaks, which the template may reflow freely.
"""

import html
import re

_TAG = re.compile(r'<[^>]*>')


def text_of(page: str) -> str:
  """The page's text: tags removed, entities decoded, whitespace one space."""
  return ' '.join(html.unescape(_TAG.sub(' ', page)).split())
