// PMS serial bridge, protocol version 1 (docs/serial_protocol.md): reference sketch.
//
// Board: Teensy 3.2 or 3.6 (Teensyduino), USB serial; PJRC's Encoder library.
// This sketch is a starting point: it has NOT been compiled or run by this repository's
// tests (the emulator, src/pms_driver/pms_driver/serial_emulator.py, is what is tested).
//
// Wiring and analog front ends (see docs/bridge_firmware/README.md):
//   encoder A/B -> pins 2/3 (interrupt pins), 5 V encoders through a level shifter;
//   tachometer  -> +-10 V scaled to 0..3.3 V with a 1.65 V bias -> A0 (13-bit ADC);
//   DAC A14     -> 0..3.3 V shifted and scaled to +-2.5 V -> amplifier input.

#include <Encoder.h>

static const uint8_t PROTOCOL_VERSION = 1;
static const uint16_t BOARD_ID = 0x0001;
static const uint32_t COUNTS_PER_REV = 2048;           // 512 lines, x4 decoding
static const int16_t DAC_CODE_LIMIT = 2047;            // 12-bit DAC, mid-scale 2048
static const float DAC_VOLTS_PER_CODE = 2.5f / 2047;   // after the output stage
static const int TACH_PIN = A0;
#if defined(__MK66FX1M0__)
static const int DAC_PIN = A21;                        // Teensy 3.6: DAC0
#else
static const int DAC_PIN = A14;                        // Teensy 3.2: DAC
#endif
static const int16_t ADC_MID = 4096;                   // 13 bits, 1.65 V bias
// 0.02 V per rad/s at the tach, 20 V span onto 8192 counts: 8.192 counts per rad/s
static const float TACH_COUNTS_PER_RAD_S = 0.02f * 8192.0f / 20.0f;
static const uint32_t WATCHDOG_US = 250000;

enum : uint8_t {
  HELLO = 0x01, REQUEST = 0x02, COMMAND = 0x03, ZERO = 0x04, GET_COUNTERS = 0x05,
  HELLO_ACK = 0x81, SAMPLE = 0x82, COUNTERS = 0x83,
};
enum : uint16_t { DAC_CLAMPED = 0x0001, WATCHDOG = 0x0002, TACH_OVERRANGE = 0x0004,
                  RX_ERRORS = 0x0008 };

Encoder encoder(2, 3);
int16_t dacCode = 0;
uint16_t status = 0;
uint16_t txSeq = 0;
int32_t lastRxSeq = -1;
uint32_t lastHostFrameUs = 0;
uint32_t rxFrames = 0, rxCrcErrors = 0, rxGarbage = 0, rxDropped = 0, rxMalformed = 0;
uint32_t watchdogTrips = 0, errorsReported = 0;
uint8_t rx[64];
uint8_t rxLength = 0;

uint16_t crc16(const uint8_t *data, uint8_t length) {  // CRC-16/CCITT-FALSE
  uint16_t crc = 0xFFFF;
  while (length--) {
    crc ^= (uint16_t)(*data++) << 8;
    for (uint8_t bit = 0; bit < 8; bit++) crc = crc & 0x8000 ? (crc << 1) ^ 0x1021 : crc << 1;
  }
  return crc;
}

// little-endian writers into a payload buffer
uint8_t put16(uint8_t *p, uint16_t v) { p[0] = v; p[1] = v >> 8; return 2; }
uint8_t put32(uint8_t *p, uint32_t v) { put16(p, v); put16(p + 2, v >> 16); return 4; }
uint8_t putFloat(uint8_t *p, float v) { uint32_t u; memcpy(&u, &v, 4); return put32(p, u); }

void sendFrame(uint8_t type, const uint8_t *payload, uint8_t length) {
  uint8_t frame[40] = {0xA5, 0x5A, length, type};
  put16(frame + 4, txSeq++);
  memcpy(frame + 6, payload, length);
  put16(frame + 6 + length, crc16(frame + 2, 4 + length));
  Serial.write(frame, 8 + length);
}

void writeDac(int16_t code) {
  dacCode = code;
  analogWrite(DAC_PIN, code + 2048);
}

void sendSample(uint16_t requestSeq) {
  uint32_t now = micros();                     // latch everything at once
  int32_t count = encoder.read();
  int16_t tach = analogRead(TACH_PIN) - ADC_MID;
  uint16_t flags = status;
  if (tach <= -ADC_MID + 1 || tach >= ADC_MID - 2) flags |= TACH_OVERRANGE;
  uint32_t errors = rxCrcErrors + rxGarbage + rxDropped + rxMalformed;
  if (errors != errorsReported) { flags |= RX_ERRORS; errorsReported = errors; }
  uint8_t p[16], n = 0;
  n += put16(p + n, requestSeq);
  n += put32(p + n, now);
  n += put32(p + n, (uint32_t)count);
  n += put16(p + n, (uint16_t)tach);
  n += put16(p + n, (uint16_t)dacCode);
  n += put16(p + n, flags);
  sendFrame(SAMPLE, p, n);
}

void handle(uint8_t type, uint16_t seq, const uint8_t *payload, uint8_t length) {
  uint8_t p[32], n = 0;
  if (type == COMMAND && length == 2) {
    int16_t code = (int16_t)(payload[0] | payload[1] << 8);
    status &= ~(DAC_CLAMPED | WATCHDOG);
    if (code > DAC_CODE_LIMIT || code < -DAC_CODE_LIMIT) {
      code = code > 0 ? DAC_CODE_LIMIT : -DAC_CODE_LIMIT;
      status |= DAC_CLAMPED;
    }
    writeDac(code);
  } else if (type == REQUEST && length == 0) {
    sendSample(seq);
  } else if (type == ZERO && length == 0) {
    encoder.write(0);
    sendSample(seq);
  } else if (type == HELLO && length == 1) {
    writeDac(0);                               // a new session starts at rest
    status = 0;
    p[n++] = PROTOCOL_VERSION;
    n += put16(p + n, BOARD_ID);
    n += put32(p + n, COUNTS_PER_REV);
    n += putFloat(p + n, TACH_COUNTS_PER_RAD_S);
    n += putFloat(p + n, DAC_VOLTS_PER_CODE);
    n += put16(p + n, DAC_CODE_LIMIT);
    sendFrame(HELLO_ACK, p, n);
  } else if (type == GET_COUNTERS && length == 0) {
    n += put16(p + n, seq);
    n += put32(p + n, rxFrames);
    n += put32(p + n, rxCrcErrors);
    n += put32(p + n, rxGarbage);
    n += put32(p + n, rxDropped);
    n += put32(p + n, rxMalformed);
    n += put32(p + n, watchdogTrips);
    sendFrame(COUNTERS, p, n);
  } else {
    rxMalformed++;
  }
}

void discard(uint8_t count) {
  memmove(rx, rx + count, rxLength - count);
  rxLength -= count;
}

// The receiver of section 7, without its look-ahead (host frames are short and regular).
void receive(uint8_t byte) {
  if (rxLength == sizeof rx) { discard(1); rxGarbage++; }
  rx[rxLength++] = byte;
  while (rxLength >= 2) {
    if (rx[0] != 0xA5 || rx[1] != 0x5A) { discard(1); rxGarbage++; continue; }
    if (rxLength < 6) return;
    uint8_t length = rx[2];
    if (length > 32) { discard(1); rxCrcErrors++; continue; }
    if (rxLength < 8 + length) return;
    uint16_t crc = rx[6 + length] | rx[7 + length] << 8;
    if (crc != crc16(rx + 2, 4 + length)) { discard(1); rxCrcErrors++; continue; }
    uint16_t seq = rx[4] | rx[5] << 8;
    if (lastRxSeq >= 0) {
      uint16_t gap = seq - (uint16_t)lastRxSeq - 1;
      if (gap < 0x8000) rxDropped += gap;
    }
    lastRxSeq = seq;
    rxFrames++;
    lastHostFrameUs = micros();
    handle(rx[3], seq, rx + 6, length);
    discard(8 + length);
  }
}

void setup() {
  analogWriteResolution(12);
  analogReadResolution(13);
  writeDac(0);
  Serial.begin(1000000);                       // USB: the rate is ignored
}

void loop() {
  while (Serial.available()) receive(Serial.read());
  if (dacCode != 0 && micros() - lastHostFrameUs > WATCHDOG_US) {
    writeDac(0);
    status |= WATCHDOG;
    watchdogTrips++;
  }
}
