// Tick steps for axes: 1, 2 or 5 times a power of ten.

export function niceStep(span, ticks) {
  const raw = span / Math.max(ticks, 1);
  const decade = 10 ** Math.floor(Math.log10(raw));
  const mantissa = raw / decade;
  return decade * (mantissa < 1.5 ? 1 : mantissa < 3.5 ? 2 : mantissa < 7.5 ? 5 : 10);
}
