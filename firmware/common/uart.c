#include "uart.h"

#include <avr/interrupt.h>
#include <avr/io.h>

#include "clock.h"
#include "config.h"

#define RX_SIZE 64U  /* powers of two: the indices wrap by masking */
#define TX_SIZE 256U

static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head, tx_tail; /* uint8_t wraps at 256 = TX_SIZE */
volatile uint8_t uart_rx_overruns;
volatile uint8_t uart_tx_waiting;

void uart_init(void) {
    UCSR0A = _BV(U2X0); /* before UBRR0: simavr derives the byte time when UBRR0 is written */
    UBRR0 = (uint16_t)((F_CPU + 4UL * BAUD) / (8UL * BAUD) - 1UL);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

ISR(USART_RX_vect) {
    uint8_t status = UCSR0A;
    uint8_t byte = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1U) & (RX_SIZE - 1U));
    if (status & (_BV(FE0) | _BV(DOR0))) uart_rx_overruns++; /* framing error or hardware overrun */
    if (next == rx_tail) {
        uart_rx_overruns++;
        return;
    }
    rx_buf[rx_head] = byte;
    rx_head = next;
    wake_events |= EVENT_RX;
}

ISR(USART_UDRE_vect) { /* every 10 us while sending at 1 Mbaud: kept short */
    uint8_t tail = tx_tail, head = tx_head;
    if (head == tail) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tail];
    tx_tail = ++tail;
    if (uart_tx_waiting && (uint8_t)(head - tail) < TX_SIZE / 2U) {
        uart_tx_waiting = 0;
        wake_events |= EVENT_TX;
    }
}

int16_t uart_getc(void) {
    if (rx_head == rx_tail) return -1;
    uint8_t byte = rx_buf[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1U) & (RX_SIZE - 1U));
    return byte;
}

uint8_t uart_tx_free(void) { return (uint8_t)(TX_SIZE - 1U - (uint8_t)(tx_head - tx_tail)); }

void uart_write(const uint8_t *data, uint8_t n) {
    for (uint8_t i = 0; i < n; i++) {
        tx_buf[tx_head] = data[i];
        tx_head++;
    }
    UCSR0B |= _BV(UDRIE0);
}
